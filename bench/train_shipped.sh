#!/usr/bin/env bash
# The recipe of the shipped checkpoint remote_ros/data/remote_sim.pt (docs/training.md, figures
# in docs/results.md), step by step, each step reading only what an earlier step wrote. Run from
# the repository root after `make setup`:
#     bash bench/train_shipped.sh                  # every step, in order (hours)
#     bash bench/train_shipped.sh pose more        # only the named steps (their inputs must exist)
#     bash bench/train_shipped.sh --dry-run [STEP]  # print the commands, run nothing
# Steps, in order:
#   flow           FastFlowNet pre-training on exact simulator flow       -> runs/flow_pre
#   warm           warm start of the `remote` config from the 64 x 64 file shipped at commit
#                  WARM_FROM (taken from git history)                     -> runs/ship/init.pt
#   pose           the pose network, FastFlowNet frozen                   -> runs/ship
#   more           pose run continued with twice the colon sequences      -> runs/more
#   more-calibrate output scales fitted on held-out nasal sequences       -> runs/more/calibrated.pt
#   more-ship      fp16 copy with provenance                              -> runs/more/shipped.pt
#   colon          fine-tuning with plain (not randomised) colon sequences -> runs/colon
#   calibrate      output scales again                                    -> runs/colon/calibrated.pt
#   pair-error     the network's per-pair error on held-out nasal seeds   -> runs/colon/pair_error.json
#   covariance     the fused covariance's calibration on held-out nasal seeds -> runs/colon/covariance.json
#   ship           the shipped file                                  -> remote_ros/data/remote_sim.pt
# Wall times on the 2-core development machine are in docs/results.md.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
dry_run=0
if [[ ${1:-} == --dry-run ]]; then
    dry_run=1
    shift
else
    source install/setup.bash
fi
all_steps="flow warm pose more more-calibrate more-ship colon calibrate pair-error covariance ship"
steps=${*:-$all_steps}
# The file the warm step starts from: remote_ros/data/remote_sim.pt as shipped at this commit
# (the `remote` config at 64 x 64, "plane" attention, 29 epochs).
WARM_FROM=4d5733c
NOTE="recipe: bash bench/train_shipped.sh; figures: docs/results.md"

# Each command, printed one per line (shell-quoted) with --dry-run, else run.
run() {
    if ((dry_run)); then
        printf '%q ' "$@"
        printf '\n'
    else
        "$@"
    fi
}

# Domain-randomised simulator data (remote_core.sim.randomised_config), rendered at 160 x 160
# and area-resized to the 128 x 128 network input. Seeds are disjoint from every held-out seed.
specs() {  # specs FIRST LAST SCENE FRAMES [SUFFIX]
    for s in $(seq "$1" "$2"); do printf 'sim:%d:%d:%s:160x160%s ' "$s" "$4" "$3" "${5:+:$5}"; done
}

for step in $steps; do
    if [[ " $all_steps " != *" $step "* ]]; then
        echo "unknown step $step (the steps: $all_steps)" >&2
        exit 2
    fi
done

for step in $steps; do
    case $step in
    flow)
        # Pinhole (no lens distortion) so the exact flow labels hold.
        run remote train-flow --mode pretrain \
            --data $(specs 5000 5047 nasal 40 random_pinhole) $(specs 5100 5123 colon 40 random_pinhole) \
            --val $(specs 5900 5901 nasal 40 random_pinhole) $(specs 5910 5911 colon 40 random_pinhole) \
            --input-size 128 128 --epochs 100 --steps-per-epoch 60 --batch-size 8 --lr 2e-4 \
            --time-limit 24 --threads 2 --no-progress --out runs/flow_pre
        ;;
    warm)
        run mkdir -p runs/warm
        if ((dry_run)); then
            echo "git show $WARM_FROM:remote_ros/data/remote_sim.pt > runs/warm/predecessor.pt"
        else
            git show "$WARM_FROM:remote_ros/data/remote_sim.pt" >runs/warm/predecessor.pt
        fi
        run python bench/warm_start.py runs/warm/predecessor.pt runs/ship/init.pt \
            --config remote --input-size 128 128
        ;;
    pose)
        run remote train --init runs/ship/init.pt --flow-weights runs/flow_pre/flow_best.pt \
            --data $(specs 6000 6063 nasal 100 random) $(specs 6100 6123 colon 100 random) \
            --val $(specs 6900 6902 nasal 150 random) \
            --crop center --batch-size 16 --steps-per-epoch 100 --lr 5e-4 --loss-init -6.91 -3 \
            --mirror --bf16 --cache-frames --threads 1 --epochs 200 --time-limit 88 \
            --no-progress --out runs/ship
        ;;
    more)
        # New optimiser at the decayed lr; the loss weights continue from epoch 12's values.
        run remote train --init runs/ship/last.pt \
            --data $(specs 6000 6063 nasal 100 random) $(specs 6100 6147 colon 100 random) \
            --val $(specs 6900 6902 nasal 150 random) $(specs 6910 6911 colon 150 random) \
            --crop center --batch-size 16 --steps-per-epoch 100 --lr 4e-4 --loss-init -7.45 -3.54 \
            --mirror --bf16 --cache-frames --threads 1 --epochs 200 --time-limit 80 \
            --no-progress --out runs/more
        ;;
    more-calibrate)
        run python bench/calibrate_output.py runs/more/best.pt runs/more/calibrated.pt \
            --data $(specs 3400 3405 nasal 200 random)
        ;;
    more-ship)
        run python bench/ship_checkpoint.py runs/more/calibrated.pt runs/more/shipped.pt \
            --note "$NOTE"
        ;;
    colon)
        # From the calibrated, shipped output of `more`: the nasal and randomised colon data
        # of `more` plus 24 plain colon sequences, lr halved.
        run remote train --init runs/more/shipped.pt \
            --data $(specs 6000 6063 nasal 100 random) $(specs 6100 6147 colon 100 random) \
            $(specs 6150 6173 colon 100) \
            --val $(specs 6900 6902 nasal 150 random) $(specs 6910 6911 colon 150 random) \
            $(specs 6920 6921 colon 150) \
            --crop center --batch-size 16 --steps-per-epoch 100 --lr 2e-4 --loss-init -7.45 -3.54 \
            --mirror --bf16 --cache-frames --threads 1 --epochs 200 --time-limit 65 \
            --no-progress --out runs/colon
        ;;
    calibrate)
        run python bench/calibrate_output.py runs/colon/best.pt runs/colon/calibrated.pt \
            --data $(specs 3400 3405 nasal 200 random)
        ;;
    pair-error)
        # The fusion filter's floor on the network's variance (docs/results.md).
        run python bench/fit_pair_error.py runs/colon/calibrated.pt runs/colon/pair_error.json \
            --seeds $(seq 7966 7989) --frames 60 \
            --keyframe-motion-px 1.5 --keyframe-max-span 16 --rule-frames 120
        ;;
    covariance)
        # Fitted on the chain as it ships: the pair error above, the keyframe rule below.
        run python bench/fit_covariance.py runs/colon/calibrated.pt runs/colon/covariance.json \
            --pair-error runs/colon/pair_error.json --keyframe-motion-px 1.5 \
            --keyframe-max-span 16 --frames 120 --workers 2
        ;;
    ship)
        run python bench/ship_checkpoint.py runs/colon/calibrated.pt remote_ros/data/remote_sim.pt \
            --note "$NOTE" --pair-error runs/colon/pair_error.json \
            --covariance-calibration runs/colon/covariance.json \
            --keyframe-motion-px 1.5 --keyframe-max-span 16
        ;;
    *)
        echo "unknown step $step (the steps: $all_steps)" >&2
        exit 2
        ;;
    esac
done
