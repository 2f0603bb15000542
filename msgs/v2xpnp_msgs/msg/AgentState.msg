# Small per-step state of one agent (CAV or RSU), published before its feature so a
# receiver can check range and age without touching the payload.
uint8 AGENT_CAV = 0
uint8 AGENT_RSU = 1

# stamp: time of the pose; frame_id: map.
std_msgs/Header header
# Agent name, e.g. cav1 or rsu2 (also the TF prefix <agent>/lidar).
string agent_id
# V2X-Real convention: >= 0 for CAVs, < 0 for infrastructure.
int32 agent_index
uint8 agent_type
# Pose of <agent>/lidar in map.
geometry_msgs/Pose pose
# Velocity in the agent's own frame.
geometry_msgs/Twist twist

#@tail Fields below came with signed states (issue 14 item 3): a message recorded
# before them ends above and decodes with them zero and empty (unsigned).
# The agent's step counter, the sequence of the BevFeature sent with this state.
uint32 sequence
# Ed25519 signature (64 bytes) by agent_id's key over this message with signature
# empty (v2xpnp_msgs::auth); empty: unsigned.
uint8[] signature
