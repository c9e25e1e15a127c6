# shellcheck shell=bash
# The settings the `nenv eval` studies share (scripts/product_study.sh,
# scripts/compensation_rule_study.sh), each one overridable from the environment: the render size,
# spp at equal spp, the reference's spp, threads (0: every core), the binary, the maps' folder.
SIZE=${SIZE:-200x125}
SPP=${SPP:-32}
REF_SPP=${REF_SPP:-512}
THREADS=${THREADS:-0}
NENV=${NENV:-target/release/nenv}
DATA=${DATA:-/work/shared/data/envmaps}
