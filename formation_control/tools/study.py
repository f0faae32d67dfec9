"""The in-process commands: ``simulate``, ``compare``, ``report`` (no ROS needed).

They run the engine (:mod:`formation_control.core.engine`) and read or write bags with the
``rosbags`` library (:mod:`formation_control.bag`); the metrics and figures come from
:mod:`formation_control.analysis`, the same for an engine run and for any bag.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path
from typing import TextIO

from formation_control.core import design
from formation_control.core.config import ConfigError, positive
from formation_control.core.params import Scenario, load_scenario, scenario_from_dict
from formation_control.core.recording import RunArrays
from formation_control.ros.names import SCENARIO_TOPIC

#: The paper's comparisons (section 4): variant name -> changes to the scenario's variant
#: (``comm_noise_std`` None: filled in from --noise-std). ``noise_backstepping`` is the
#: baseline under the same noise (figure 6D-F); ``paper_gains`` runs the paper's printed
#: observer and estimator gains in its summed consensus (:func:`with_paper_gains`), so
#: that the effect of our gain decisions shows side by side.
VARIANTS: dict[str, dict] = {
    'proposed': {},
    'cde': {'estimator': 'cde'},
    'backstepping': {'controller': 'backstepping'},
    'smc': {'controller': 'smc'},
    'no_observer': {'observer': 'none'},
    'comm_noise': {'comm_noise_std': None},
    'noise_backstepping': {'controller': 'backstepping', 'comm_noise_std': None},
    'paper_gains': {'consensus': 'paper'},
}


class ProgressBar:
    """A one-line progress bar on stderr for runs that take more than a moment."""

    def __init__(self, label: str, stream: TextIO = sys.stderr, width: int = 30) -> None:
        """Prepare a bar titled ``label``; nothing is printed until a second has passed."""
        self.label, self.stream, self.width = label, stream, width
        self.started = time.perf_counter()
        self.last_percent = -1
        self.shown = False
        # a log file or pipe gets no bar: only a terminal redraws a line in place
        self.live = bool(getattr(stream, 'isatty', lambda: False)())

    def __call__(self, done: int, total: int) -> None:
        """Update the bar to ``done`` of ``total`` steps."""
        percent = 100 * done // max(total, 1)
        if not self.live or percent == self.last_percent:
            return
        self.last_percent = percent
        if not self.shown and time.perf_counter() - self.started < 1.0 and done < total:
            return
        self.shown = True
        filled = self.width * percent // 100
        bar = '#' * filled + '.' * (self.width - filled)
        end = '\n' if done >= total else ''
        self.stream.write(f'\r{self.label} [{bar}] {percent:3d}%{end}')
        self.stream.flush()


def load(path: str | Path, duration: float | None = None) -> Scenario:
    """Load a scenario, with ``--duration`` simulated seconds if given (ConfigError)."""
    scn = load_scenario(path)
    if duration is not None:
        positive(duration, '--duration')
        scn = scn.replace(scenario=dataclasses.replace(scn.scenario, duration=duration))
    return scn


def _remove_bag(path: Path) -> None:
    """Remove a previous bag directory written by this tool (never anything else)."""
    if not (path / 'metadata.yaml').exists():
        raise ConfigError(str(path), 'exists and is not a bag; refusing to overwrite it')
    shutil.rmtree(path)


def simulate_to(scn: Scenario, out: Path, storage: str = 'mcap', label: str = 'simulate',
                quiet: bool = False) -> tuple[RunArrays, dict]:
    """Run the engine, write DIR/bag, DIR/metrics.json and DIR/figures; return run, metrics."""
    from formation_control import analysis, bag
    from formation_control.core import engine

    out.mkdir(parents=True, exist_ok=True)
    run = engine.run(scn, progress=None if quiet else ProgressBar(label))
    bag_path = out / 'bag'
    if bag_path.exists():
        _remove_bag(bag_path)
    bag.write_run(bag_path, run, storage=storage)
    metrics = analysis.metrics(run)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    analysis.figures(run, out / 'figures')
    return run, metrics


def simulate(args: argparse.Namespace) -> int:
    """Run one scenario in-process; write bag, metrics, figures; print the summary."""
    from formation_control import analysis

    scn = load(args.config, args.duration)
    out = Path(args.out)
    _, metrics = simulate_to(scn, out, args.storage)
    print(analysis.summary_text(metrics))
    print(f'wrote {out / "bag"}, {out / "metrics.json"}, {out / "figures"}/')
    return 0


def with_paper_gains(scn: Scenario) -> Scenario:
    """Return ``scn`` with the paper's printed observer and estimator gains (eq 3's sum)."""
    gains = dataclasses.replace(scn.gains, estimator=design.PRINTED_ESTIMATOR,
                                observer=design.PRINTED_OBSERVER)
    return scn.replace(gains=gains, variant=dataclasses.replace(scn.variant, consensus='paper'))


def variant_scenarios(scn: Scenario, noise_std: float) -> dict[str, Scenario]:
    """Return the paper's comparison variants of a scenario.

    ``paper_gains`` is left out, with a note on stderr, when the printed gains cannot run
    on the scenario (their sampled consensus is unstable on larger graphs).
    """
    variants = {}
    for name, changes in VARIANTS.items():
        changes = {k: noise_std if v is None else v for k, v in changes.items()}
        if name == 'paper_gains':
            try:
                variants[name] = with_paper_gains(scn)
            except ConfigError as exc:
                print(f'compare: no paper_gains variant: the printed gains are refused on '
                      f'this scenario ({exc})', file=sys.stderr)
            continue
        variants[name] = scn.with_variant(**changes) if changes else scn
    return variants


def compare(args: argparse.Namespace) -> int:
    """Run the paper's variants; write a table and figures 2-6 from the recorded bags."""
    from formation_control import analysis, bag

    positive(args.noise_std, '--noise-std')
    scn = load(args.config, args.duration)
    out = Path(args.out)
    runs = {}
    for name, variant in variant_scenarios(scn, args.noise_std).items():
        run, _ = simulate_to(variant, out / 'runs' / name, args.storage, label=f'{name:>12}')
        recorded = bag.read_run(out / 'runs' / name / 'bag')
        recorded.wall_s = run.wall_s
        runs[name] = recorded
    markdown, rows = analysis.comparison_table(runs)
    (out / 'comparison.md').write_text(markdown + '\n')
    (out / 'comparison.json').write_text(json.dumps(rows, indent=2) + '\n')
    analysis.comparison_figures(runs, out / 'figures')
    print(markdown)
    print(f'wrote {out / "comparison.md"}, {out / "comparison.json"}, {out / "figures"}/')
    return 0


def report(args: argparse.Namespace) -> int:
    """Turn a bag written by this project into metrics.json and figures."""
    from formation_control import analysis, bag
    from formation_control.bag.source import BagError

    path = Path(args.bag)
    run = bag.read_run(path)      # BagError (one line) if it cannot be read
    try:                          # the metrics need the formation: trust nothing in the bag
        scenario_from_dict(run.scenario)
    except ConfigError as exc:
        raise BagError(str(path), f'no usable {SCENARIO_TOPIC} in the bag, the metrics need '
                       f'it ({exc})') from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = analysis.metrics(run)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    analysis.figures(run, out / 'figures')
    print(analysis.summary_text(metrics))
    print(f'wrote {out / "metrics.json"}, {out / "figures"}/')
    return 0
