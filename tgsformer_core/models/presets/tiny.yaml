# CPU-sized TGSFormer (2 cores): the `paper` architecture with smaller widths, sensor depth as
# the depth prior (no pretrained parts), 2 GSE blocks (as the paper's Table 3) and a DTE without
# image re-sampling (CCA, sparse self-encoding, FFN, refinement), chosen for the <= 150 ms
# embodied-step target (see benchmarks/bench_model.py). Default of the ROS node and the demo.
# Confidence / CAVF values are the paper's (p = 3, H_max = 3 nats, T = 0.2, 0.12 m).
variant: tgsformer
image_hw: [240, 320]
embed_dim: 48
n_classes: 12
image_encoder:
  backbone: simple_cnn
  cnn_channels: [16, 24, 32, 48, 64]
  pretrained_path: null
  lr_mult: 0.1
  normalize_imagenet: true
depth_prior:
  source: sensor                # RGB-D input: depth image in metres (0 / NaN invalid)
  sensor_feature_channels: 32
  sensor_depth_scale_m: 5.0
lifter:
  grid_hw: [30, 40]
  min_depth_m: 0.1
  max_depth_m: 10.0
  scale_min_m: 0.01
  scale_max_m: 0.16
encoder_block:
  n_blocks: 2
  sparse_voxel_m: 0.12
  n_learned_points: 2
  n_weight_groups: 4
  ffn_ratio: 2
  max_mean_delta_m: 0.2
temporal:
  mode: dual
  modulation: v+a
  n_heads: 4
  image_aggregation: false
  confidence_transform: power
  confidence_p: 3.0
  confidence_h_max: 3.0
  stage2_lr_mult: 0.1
fusion:
  enabled: true
  voxel_size_m: 0.12
  temperature: 0.2
  p: 3.0
  h_max: 3.0
  confidence_transform: power
memory:
  near_m: 0.05
  far_m: 10.0
  cell_size_m: 1.0
splat:
  radius_sigma: 3.0
