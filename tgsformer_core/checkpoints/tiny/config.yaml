variant: tgsformer
image_hw:
- 240
- 320
embed_dim: 48
n_classes: 12
image_encoder:
  backbone: simple_cnn
  width_coefficient: 2.0
  depth_coefficient: 3.1
  drop_connect_rate: 0.2
  cnn_channels:
  - 16
  - 24
  - 32
  - 48
  - 64
  pretrained_path: null
  lr_mult: 0.1
  normalize_imagenet: true
depth_prior:
  source: sensor
  local_path: null
  vit_hidden_size: 768
  vit_num_heads: 12
  vit_num_layers: 12
  vit_out_indices:
  - 3
  - 6
  - 9
  - 12
  neck_hidden_sizes:
  - 96
  - 192
  - 384
  - 768
  fusion_hidden_size: 128
  max_depth_m: 20.0
  input_hw: null
  sensor_feature_channels: 32
  sensor_depth_scale_m: 5.0
lifter:
  grid_hw:
  - 30
  - 40
  min_depth_m: 0.1
  max_depth_m: 10.0
  scale_min_m: 0.01
  scale_max_m: 0.16
  init_scale_logit: 0.0
  init_opacity_logit: 0.0
  init_sem_std: 0.0
  geometric_input: true
  floor_z_m: 0.0
encoder_block:
  n_blocks: 2
  sparse_voxel_m: 0.12
  n_learned_points: 2
  fixed_point_scale: 0.45
  learned_offset_max: 1.5
  n_weight_groups: 4
  ffn_ratio: 2
  max_mean_delta_m: 0.2
  dropout: 0.0
temporal:
  mode: dual
  modulation: v+a
  n_heads: 4
  confidence_transform: power
  confidence_p: 3.0
  confidence_h_max: 3.0
  image_aggregation: false
  max_attention_pairs: 16777216
  stage2_lr_mult: 0.1
fusion:
  enabled: true
  voxel_size_m: 0.12
  temperature: 0.2
  p: 3.0
  h_max: 3.0
  confidence_transform: power
  origin_m:
  - 0.0
  - 0.0
  - 0.0
memory:
  near_m: 0.05
  far_m: 10.0
  cell_size_m: 1.0
splat:
  radius_sigma: 3.0
allow_random_weights: false
