"""The alpha schedule decision (a script, not a test): smoothness against exact tracking.

The designed estimator (normalised consensus) has alpha(t) = max(exp(-c t), alpha_min)
with alpha_min = T k_b / (beta_v - T k_a): the steepest sampled update moves a fraction
beta_v of the way to the neighbours' average. This script varies beta_v (so alpha_min)
and c around the design and measures, in-process at 100 Hz:
- on the paper scenario (designed gains): worst final and RMS (last 5 s) slot error, total
  variation of v_cmd per second and max |dv_cmd/dt|; the same with communication noise
  (std 0.05 on every transmitted component, the figure 6D-F variant);
- with the paper's leader on the issue's larger teams (a path of 6 linked at one end, a
  star of 8 linked at a leaf, a random graph of 10 with 2 leader links): worst final error.
It also runs, for reference, config/paper.yaml as it is and its gains before the design
(the paper's summed consensus, k_x = 20, alpha_min = 0.2).
Writes bench/results_alpha.json and prints the table for docs/paper-notes.md.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import yaml

from formation_control.core import design, engine, generators
from formation_control.core.leader import acceleration_bounds, slot_positions
from formation_control.core.params import ConfigError, Scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
PAPER = yaml.safe_load((ROOT / 'config' / 'paper.yaml').read_text())


def paper_designed() -> dict:
    data = copy.deepcopy(PAPER)
    del data['gains']
    data['variant'].pop('consensus')
    return data


def team(n: int, kind: str, links: int = 1, leaf: bool = False) -> dict:
    data = generators.scenario_dict(n, kind, 'wedge', leader_links=links, seed=1, heading=0.0)
    data['leader'] = copy.deepcopy(PAPER['leader'])     # the paper's sinusoid
    if leaf:
        for f in data['followers']:
            f['leader_link'] = 1.0 if f['id'] == 2 else 0.0
    return data


CASES = {'paper': paper_designed, 'path6': lambda: team(6, 'path'),
         'star8': lambda: team(8, 'star', leaf=True),
         'random10': lambda: team(10, 'random', links=2)}


def with_rules(data: dict, rules: design.Rules) -> Scenario:
    scn = scenario_from_dict(data)
    dv, dw = acceleration_bounds(scn.leader, scn.scenario.duration)
    gains = design.design_estimator(scn.scenario.control_period, dv, dw, rules)
    return scn.replace(gains=dataclasses.replace(scn.gains, estimator=gains))


def measure(scn: Scenario) -> dict:
    run = engine.run(scn)
    offsets = np.array([f.offset for f in scn.followers], float)
    slots = slot_positions(run.leader, offsets, scn.leader_frame)
    err = np.linalg.norm(run.truth[..., :2] - slots, axis=-1)
    late = run.t >= run.t[-1] - 5.0
    dv = np.diff(run.cmd[..., 0], axis=0)
    return {'final_m': float(err[-1].max()),
            'rms_last5s_m': float(np.sqrt((err[late] ** 2).mean(axis=0)).max()),
            'after20s_max_m': float(err[run.t >= 20.0].max()),
            'tv_v_cmd_per_s': float(np.abs(dv).sum(axis=0).max() / run.t[-1]),
            'max_dv_cmd_dt': float(np.abs(dv).max() / scn.scenario.control_period)}


#: config/paper.yaml's estimator before the design, with the paper's (summed) consensus.
BEFORE = {'ka1': 15.0, 'ka2': 15.0, 'kb1': 5.0, 'kb2': 5.0, 'kx': 20.0, 'ky': 20.0,
          'ktheta': 20.0, 'c': 1.0, 'alpha_min': 0.2}


def explicit(data: dict, estimator: dict | None, consensus: str) -> dict:
    """Give a scenario explicit gains (config/paper.yaml's, estimator replaced)."""
    data = copy.deepcopy(data)
    data['gains'] = copy.deepcopy(PAPER['gains'])
    if estimator is not None:
        data['gains']['estimator'] = dict(estimator)
    data['variant'] = {**data.get('variant', {}), 'consensus': consensus}
    return data


def row(rules: design.Rules | str) -> dict:
    out: dict = {}
    for name, make in CASES.items():
        if rules == 'before':
            data = explicit(make(), BEFORE, 'paper')
        elif rules == 'paper.yaml':
            data = explicit(make(), None, 'normalised')
        else:
            data = None
        try:
            scn = scenario_from_dict(data) if data is not None else with_rules(make(), rules)
        except ConfigError as exc:
            out[name] = {'refused': str(exc)}
            continue
        if name == 'paper':
            out['alpha_min'] = scn.gains.estimator.alpha_min
            out['paper'] = measure(scn)
            out['paper_noise'] = measure(scn.with_variant(comm_noise_std=0.05))
        else:
            out[name] = measure(scn)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--out', default=str(ROOT / 'bench' / 'results_alpha.json'))
    args = parser.parse_args()
    base = design.RULES
    variants: dict = {'before: paper consensus, k_x 20, alpha_min 0.2': 'before',
                      'config/paper.yaml (k_b 5)': 'paper.yaml'}
    for beta in (0.5, 0.7, 0.9, 1.0):
        variants[f'beta_v {beta}, c {base.c}'] = dataclasses.replace(base, velocity_step=beta)
    for c in (0.3, 3.0):
        variants[f'beta_v {base.velocity_step}, c {c}'] = dataclasses.replace(base, c=c)
    started = time.perf_counter()
    results = {name: row(rules) for name, rules in variants.items()}
    results['_wall_s'] = time.perf_counter() - started
    Path(args.out).write_text(json.dumps(results, indent=2) + '\n')
    print('| variant | alpha_min | paper final / RMS [m] | TV [m/s per s] | max dv/dt | '
          'noise: TV / max dv/dt / final | path6 | star8 | random10 |')
    print('|---|---|---|---|---|---|---|---|---|')
    for name, r in results.items():
        if name.startswith('_'):
            continue
        p, q = r['paper'], r['paper_noise']
        teams = ' | '.join('refused' if 'refused' in r[k] else f"{r[k]['final_m']:.3f}"
                           for k in ('path6', 'star8', 'random10'))
        print(f"| {name} | {r['alpha_min']:.3f} | {p['final_m']:.3f} / {p['rms_last5s_m']:.3f} "
              f"| {p['tv_v_cmd_per_s']:.3f} | {p['max_dv_cmd_dt']:.2f} | "
              f"{q['tv_v_cmd_per_s']:.2f} / {q['max_dv_cmd_dt']:.1f} / {q['final_m']:.3f} | "
              f'{teams} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
