# SN baseline for the shipped model: configs/orn_small.yaml without fusion (same network,
# same frames, same schedule), for the SN vs ORN comparison.
model:
  arch: resnet18
  width: 16
  deconv_channels: [128, 64, 32]
  pretrained: null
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
    cache_dir: runs/cache
fusion:
  enabled: false
  validate: false  # SN rows only during training (fusion on CPU is slow); final eval adds them
optim:
  lr: 0.001
  milestones: [4800]
  gamma: 0.1
batch_size: 4
steps: 6000
workers: 1
val_every: 1500
log_every: 20
checkpoint_every: 100
keep_every: 1980  # step_005940.pt starts the ORN fine-tune (configs/orn_small.yaml)
run_dir: runs/sn_small
seed: 0
threads: 1  # on the shared 2-core machine 1 thread was 9x faster than 2
