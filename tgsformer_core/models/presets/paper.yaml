# TGSFormer as in the paper (sections 3.2-3.4 + supplementary). Building it fails until
# image_encoder.pretrained_path / depth_prior.local_path point at local files, unless
# allow_random_weights: true (tests, architecture benchmarks). Sources: [P] the paper,
# [S] its supplementary, [T3] its Table 3, [PA] prior art (SplatSSC / EmbodiedOcc / GaussianFormer).
variant: tgsformer
image_hw: [480, 640]
embed_dim: 96                   # [P] 96-dim Gaussian embeddings
n_classes: 12                   # Occ-ScanNet: empty + 11
image_encoder:
  backbone: efficientnet        # EfficientNet-B7
  width_coefficient: 2.0
  depth_coefficient: 3.1
  drop_connect_rate: 0.2
  pretrained_path: null
  lr_mult: 0.1                  # [S] backbone lr x0.1
  normalize_imagenet: true
depth_prior:
  source: depth_anything        # Depth-Anything-V2 metric indoor, ViT-B, frozen
  local_path: null
  vit_hidden_size: 768
  vit_num_heads: 12
  vit_num_layers: 12
  vit_out_indices: [3, 6, 9, 12]
  neck_hidden_sizes: [96, 192, 384, 768]
  fusion_hidden_size: 128
  max_depth_m: 20.0
  input_hw: [476, 630]
lifter:
  grid_hw: [30, 40]             # [S] 30x40 lifter grid (following SplatSSC)
  min_depth_m: 0.1
  max_depth_m: 10.0
  scale_min_m: 0.01
  scale_max_m: 0.16             # [PA] SplatSSC's [0.01, 0.16] m
encoder_block:
  n_blocks: 2                   # [T3] GSE outputs 0 and 1 (the text does not state the count)
  sparse_voxel_m: 0.12
  n_learned_points: 6
  n_weight_groups: 4
  ffn_ratio: 2
  max_mean_delta_m: 0.2
temporal:
  mode: dual                    # [P] dual-stream DTE
  modulation: v+a               # [P] table 6a: C_v and C_a
  n_heads: 8
  confidence_transform: power
  confidence_p: 3.0             # [S] p = 3
  confidence_h_max: 3.0         # [S] H_max = 3 (entropy in nats: never clips, ln 11 = 2.40)
  stage2_lr_mult: 0.1           # [S] stage 2 lr x0.1
fusion:
  enabled: true
  voxel_size_m: 0.12            # [P] CAVF voxel 0.12 m
  temperature: 0.2              # [S] T = 0.2
  p: 3.0                        # [S] p = 3
  h_max: 3.0                    # [S] H_max = 3
  confidence_transform: power
memory:
  near_m: 0.05
  far_m: 10.0
  cell_size_m: 1.0
splat:
  radius_sigma: 3.0             # [PA] EmbodiedOcc: 3 sigma
allow_random_weights: false     # refuse random pretrained parts (see the header)
