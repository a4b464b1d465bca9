#!/usr/bin/env bash
# Reproduce the paper's experiments A, C and D offline: create a virtual
# environment, install flexarm_ros into it, run the three bundled scenarios and
# write each run's summary (JSON), time series (npz), recording (MCAP) and
# figures into runs/, and the figures again from each recording.
# Needs python3 (3.10 to 3.13, with venv) and access to PyPI.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
VENV="${FLEXARM_VENV:-.venv}"
OUT="${FLEXARM_OUT:-runs}"
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install --no-input --quiet --upgrade pip
"$VENV/bin/python" -m pip install --no-input --quiet .
mkdir -p "$OUT"
for scenario in nominal actuator_fault collisions; do
    echo "=== $scenario"
    # both detectors: the paper's monitor (unchanged) and the residual detector beside it
    "$VENV/bin/flexarm-sim" "$scenario" -p monitor.detector=both --summary "$OUT/$scenario.json" \
        --save "$OUT/$scenario.npz" --plot "$OUT/$scenario" --record "$OUT/$scenario.mcap"
    "$VENV/bin/flexarm-plot" "$OUT/$scenario.mcap" --out "$OUT/$scenario-from-bag" --quiet
done
echo "summaries, series, recordings and figures are in $OUT/"
