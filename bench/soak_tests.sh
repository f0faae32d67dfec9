#!/usr/bin/env bash
# Run the whole suite (`make test`) N times, each from a fresh clone of this repository's HEAD,
# and print the pass count and the id of every failed test. Not part of `make test`.
#
#   bench/soak_tests.sh N [--parallel P] [--keep] [--out DIR]
#
# --parallel P runs P suites at once (P lanes, N runs each: N*P runs in all), which is how
# the suite is checked under load. Each run's log and JUnit XML stay in DIR (default
# out/soak-<date>); a summary line per run and a final count go to stdout and DIR/summary.txt.
set -euo pipefail

usage() { echo "usage: $0 N [--parallel P] [--keep] [--out DIR]" >&2; exit 2; }
[[ $# -ge 1 && $1 =~ ^[1-9][0-9]*$ ]] || usage
runs=$1; shift
parallel=1
keep=0
repo=$(git -C "$(dirname "$0")/.." rev-parse --show-toplevel)
out="$repo/out/soak-$(date +%Y%m%d-%H%M%S)"
while [[ $# -gt 0 ]]; do
    case $1 in
        --parallel) [[ ${2:-} =~ ^[1-9][0-9]*$ ]] || usage; parallel=$2; shift 2 ;;
        --keep) keep=1; shift ;;
        --out) [[ -n ${2:-} ]] || usage; out=$2; shift 2 ;;
        *) usage ;;
    esac
done
mkdir -p "$out"
commit=$(git -C "$repo" rev-parse --short HEAD)
if [[ -n $(git -C "$repo" status --porcelain --untracked-files=no) ]]; then
    echo "note: uncommitted changes are not soaked; testing commit $commit" >&2
fi
# The clones live next to the repo's own checkout of ../shared so that tests which look for
# shared/ in a parent directory (the ros2cli install script) find it as CI does.
work=$(mktemp -d "$(dirname "$repo")/.soak.XXXXXX")
cleanup() { [[ $keep == 1 ]] || rm -rf "$work"; }
trap cleanup EXIT
trap 'echo "interrupted" >&2; kill 0; exit 130' INT TERM

# One lane runs its runs one after the other, each in a fresh clone.
lane() {
    local lane_id=$1 run clone log start status failures
    for ((run = 1; run <= runs; run++)); do
        clone="$work/lane$lane_id-run$run"
        log="$out/lane$lane_id-run$run.log"
        git clone --quiet "$repo" "$clone"
        start=$(date +%s)
        status=0
        PYTEST_ADDOPTS="-rfEs" make -C "$clone" test >"$log" 2>&1 || status=$?
        # pytest's short summary names each failure by its node id
        failures=$(grep -E '^(FAILED|ERROR) ' "$log" | sed -E 's/^(FAILED|ERROR) ([^ ]+).*/\2/' || true)
        if [[ $status == 0 ]]; then
            echo "lane $lane_id run $run: PASS in $(( $(date +%s) - start )) s"
        else
            echo "lane $lane_id run $run: FAIL (make exit $status) in $(( $(date +%s) - start )) s"
            if [[ -n $failures ]]; then
                sed 's/^/    /' <<<"$failures"
            else
                echo "    (no failed test: ruff, mypy or set-up failed; see $log)"
            fi
        fi
        # a skip says a precondition did not hold (e.g. the realtime pace under load)
        grep -E '^SKIPPED ' "$log" | sed 's/^/    /' || true
        [[ $keep == 1 ]] || rm -rf "$clone"
    done
}

echo "soak: commit $commit, $runs run(s) x $parallel lane(s), logs in $out"
for ((l = 1; l <= parallel; l++)); do
    lane "$l" >"$out/lane$l.txt" 2>&1 &
done
wait
cat "$out"/lane*.txt | tee "$out/summary.txt"
total=$((runs * parallel))
passed=$(grep -c ': PASS' "$out/summary.txt" || true)
echo "soak: $passed/$total passed (commit $commit)" | tee -a "$out/summary.txt"
[[ $passed == "$total" ]]
