#!/usr/bin/env bash
# The reproduction at CPU scale, in the order that pays: FAC's CPU default against the paper's FAC
# (reports/fac_cpu), then the paper's Figs. 5 and 6 (render-free priors: the fastest runs, then
# their learned-value variants), 3 (the cpu preset's, then the paper's mechanisms only) and 2, then
# the claims table. Every step resumes: finished runs are skipped, unfinished ones continue
# from their last checkpoint, and a configuration two suites share is trained once (--reuse copies
# it). Interrupt it at any time (Ctrl-C checkpoints) and run it again. It is long: tens of hours on
# a 2-core machine (reports/throughput.md); on a cluster, see the README's `--executor ray`.
# --drop-replay deletes a run's replay/ (~0.5 GB at 100k state frames) once it has finished, where
# no later step continues that run to more frames (fac_cpu's and fig2's are continued, so they keep it).
# To commit what has finished so far while it runs: `.venv/bin/python scripts/stage_finished.py
# reports/figN`, commit, then `priorzoo figures reports/figN --finished --out reports/figN/report`.
#   WORKERS=2 bash scripts/reproduce.sh
set -euo pipefail
cd "$(dirname "$0")/.."
pz() { .venv/bin/priorzoo "$@"; }
workers=${WORKERS:-2}

pz tune tuning --out reports/tuning --workers "$workers" --drop-replay   # the presets: tuning tasks only
pz bench fac_cpu --out reports/fac_cpu --workers "$workers"
pz bench fac_cpu --out reports/fac_cpu --variants FAC --tasks bin-picking --frames 200000 --workers "$workers"
# fig5's value spans (value_quality.csv, for the claims' matched-scale rule) and its matched oracle:
# each committed oracle calibrated to the learned value's span on its task (reports/oracles/matched)
for t in bin-picking button-press-topdown door-open door-unlock drawer-close drawer-open hammer window-close; do
  pz priors eval value=progress --task "$t" --out reports/fig5/value_quality.csv
  pz export-oracle "reports/oracles/$t" --out "reports/oracles/matched/$t" --span-like value=progress \
    --quality reports/fig5/value_quality.csv
  pz priors eval "value=oracle@reports/oracles/matched/$t" --task "$t" --out reports/fig5/value_quality.csv
done
pz bench fig5 --out reports/fig5 --reuse reports/fig6 --workers "$workers" --drop-replay
pz bench fig6 --out reports/fig6 --reuse reports/fig5 --workers "$workers" --drop-replay
pz bench fig3 --out reports/fig3 --reuse reports/fac_cpu --workers "$workers" --drop-replay
# claims 4-6 on FAC of the paper's mechanisms only (preset `mechanisms`): one prior removed at a time
pz bench fig3_mechanisms --out reports/fig3_mechanisms --workers "$workers" --drop-replay
pz bench fig2 --out reports/fig2 --reuse reports/fac_cpu --reuse reports/fig3 --reuse reports/fig2 --workers "$workers"
pz claims
