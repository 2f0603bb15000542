# One agent's compressed bird's-eye-view feature maps for one step. Everything a
# receiver needs is here: nothing about the payload is implicit.
uint8 AGENT_CAV = 0
uint8 AGENT_RSU = 1

uint8 COMMUNICATION_ONE_STEP = 0
uint8 COMMUNICATION_MULTI_STEP = 1

uint8 DTYPE_F32 = 0
uint8 DTYPE_F16 = 1
uint8 DTYPE_I8 = 2

uint8 CODEC_NONE = 0
uint8 CODEC_LZ4 = 1

# stamp: the newest frame in this feature; frame_id: the grid's frame (the agent's
# base_link: its model frame is base_link levelled and raised, see pose).
std_msgs/Header header
string agent_id
# V2X-Real convention: >= 0 for CAVs, < 0 for infrastructure.
int32 agent_index
uint8 agent_type
# Increments by one per feature sent; gaps reveal dropped messages.
uint32 sequence
# Identifies the encoder (config and weights); a receiver refuses features from an
# encoder its decompressor was not trained with.
string model_id

# Pose of the grid's frame in map at header.stamp (the newest frame's, equal to the
# last of frame_poses).
geometry_msgs/Pose pose

# Grid geometry in the grid's frame: cell (row, col) covers
# x in [x_min_m + col * resolution_m, ...), y in [y_min_m + row * resolution_m, ...).
float32 x_min_m
float32 x_max_m
float32 y_min_m
float32 y_max_m
float32 resolution_m
uint32 height
uint32 width

# Channels of the uncompressed feature and of the payload (after the 1x1 conv).
uint32 channels_full
uint32 channels
# COMMUNICATION_ONE_STEP: one map, the sender's last history_frames frames fused
# by its temporal attention (frames 1). COMMUNICATION_MULTI_STEP: one map per
# frame, each frame's own backbone map through the same 1x1 compression, for the
# frames of the sender's last history_frames steps that it has (frames 1 to
# history_frames; a missing step has no map); the receiver fuses them over time.
uint8 communication
# Frames of LiDAR history per step (T, with the current one): fused by the sender
# (one-step) or sent (multi-step).
uint32 history_frames
# Maps in the payload: 1 for one-step communication, 1 to history_frames for
# multi-step.
uint32 frames
# Stamps of the frames in the payload, oldest first, strictly increasing, the last
# one header.stamp (length frames).
builtin_interfaces/Time[] frame_stamps
# Pose of the grid's frame in map at each of frame_stamps, oldest first, the last
# one pose (length frames): a receiver warps each frame's map by its own pose.
geometry_msgs/Pose[] frame_poses

uint8 dtype
# DTYPE_I8 only: value = scale * int8.
float32 scale
uint8 codec
# Payload size after decompression: frames * channels * height * width * element size.
uint32 raw_size
# Row-major [frames, channels, height, width], little-endian; frame i is the map of
# frame_stamps[i].
uint8[] payload

#@tail Fields below came with signed features (issue 14 item 3): a message recorded
# before them ends above and decodes with them empty (unsigned).
# Ed25519 signature (64 bytes) by agent_id's key over this message with signature
# empty (v2xpnp_msgs::auth); empty: unsigned. A receiver with a trust store fuses
# only signed, fresh messages of the agents it lists.
uint8[] signature
