# Real-time CPU variant (2 cores, 2 Hz steps): 0.8 m pillars over the same range,
# two backbone blocks, 64 channels, windows up to 4, one map transformer layer.
# Feature map 50 x 88 cells of 1.6 m. Training assigns centre-based anchor positives
# (anchors.center_radius_m; inference does not read it). Full pillars keep evenly
# spaced points (pillars.sampling). The config of the shipped weights
# (models/weights/README.md: runs S1a-S7, S1a-S6 made under the name lite2).
name: lite
grid:
  x_min_m: -70.4
  x_max_m: 70.4
  y_min_m: -40.0
  y_max_m: 40.0
  z_min_m: -3.0
  z_max_m: 1.0
  voxel_m: 0.8
  feature_stride: 2
pillars:
  max_points_per_pillar: 16
  max_pillars: 12000
  channels: 32
  sampling: even
backbone:
  layer_nums: [2, 3]
  layer_strides: [2, 2]
  num_filters: [32, 64]
  upsample_strides: [1, 2]
  num_upsample_filters: [64, 64]
  out_channels: 64
temporal:
  history_frames: 5
  frame_period_secs: 0.5
  blocks: 1
  heads: 4
  time_embedding_dim: 32
  ffn_ratio: 2
spatial:
  windows: [2, 4]
  heads_after_temporal: [2, 2]
  heads_after_fusion: [4, 2]
  dim_head: 16
  ffn_ratio: 2
compression:
  ratio: 8
fusion:
  blocks: 1
  heads: 4
  dim_head: 16
  max_agents: 5
  comm_range_m: 50.0
  ffn_ratio: 2
map:
  enabled: true
  points_per_polyline: 10
  nearest: 5
  max_distance_m: 30.0
  hidden: 64
  layers: 1
  heads: 2
  bev_heads: 4
head:
  future_steps: 6
  future_period_secs: 0.5
  prediction_hidden: 64
anchors:
  sizes: [[3.9, 1.6, 1.56]]
  z_center_m: -1.0
  rotations_deg: [0.0, 90.0]
  pos_iou: 0.6
  neg_iou: 0.45
  center_radius_m: 1.2
post:
  score_threshold: 0.2
  nms_iou: 0.15
  max_candidates: 1000
  max_detections: 200
  # Platt scaling of the shipped weights' scores, fitted on validation (seeds 100 +
  # 101, 16/32/64/128 beams, V2XPnP's detections; models/RESULTS.md).
  score_calibration:
    scale: 2.520
    shift: 0.260
loss:
  reg_weight: 2.0
  cls_weight: 1.0
  pred_weight: 2.0
  focal_alpha: 0.25
  focal_gamma: 2.0
  smooth_l1_beta: 0.111111
