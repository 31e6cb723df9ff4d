# The shipped demo model: ORN = ResNet-18 (width 16) + SimpleBaseline head (deconvs
# 128/64/32) + the parameter-free IMU fusion layer, fine-tuned END TO END with the paper's
# loss (L2 before fusion + L2 on the foreground of the fused heatmaps).
# 128x128 crops of the 2000 mm box around the root -> 32x32 heatmaps, synthetic world
# rendered from the TRAIN split of the CMU clips (imupose.synthetic.splits), validation on the
# TEST clips seen by other rigs (H36M S9, S11).
#
# It starts from configs/sn_small.yaml's snapshot at step 5940 and trains 300 more steps
# with fusion in the loop (lr 1e-4, sn_small's rate after its decay). Its SN comparator
# gets the same 300 steps from the same snapshot without fusion:
#   imupose train configs/orn_small.yaml --set fusion.enabled=false \
#       --set fusion.validate=false --run-dir runs/sn_ft300
# Measured on the shared 2-core CPU (benchmarks/train_speed.py): SN 32, ORN 24 images/s.
# Reproduce the shipped file:
#   imupose train configs/sn_small.yaml
#   imupose train configs/orn_small.yaml --export src/imupose/assets/models/orn_small.pt
model:
  arch: resnet18
  width: 16
  deconv_channels: [128, 64, 32]
  pretrained: null
  init_from: runs/sn_small/step_005940.pt
data:
  source: synthetic
  skeleton: totalcapture16
  image_size: [128, 128]
  heatmap_size: [32, 32]
  sigma: 1.0
  synthetic:
    # motion: the repository's data/mocap/cmu (26 train + 8 test CMU clips, .bvh.xz), or
    # $IMUPOSE_MOCAP_DIR, or a mocap_dir key here (imupose.synthetic.mocap.resolve_mocap_dir)
    rig: "h36m:S1,S5,S6,S7,S8"
    val_rig: "h36m:S9,S11"
    step: 4
    val_step: 12
    max_val_frames: 200
    cache_dir: runs/cache  # shared with configs/sn_small.yaml (same frames)
fusion:
  enabled: true
  options: {num_depths: 16, depth_min_mm: 500.0, depth_max_mm: 8000.0, mode: cross, lam: 0.5}
  background_threshold: 0.01
  fused_loss_weight: 1.0
  validate: true
optim:
  lr: 0.0001  # = sn_small's rate after its decay at step 4800
  milestones: []
  gamma: 0.1
batch_size: 4
steps: 300
workers: 1
val_every: 300
val_batches: 16  # 64 evenly spaced validation frames (fusion rows are slow on CPU)
log_every: 5
checkpoint_every: 50
run_dir: runs/orn_small
seed: 0
threads: 1  # on the shared 2-core machine 1 thread was 9x faster than 2
