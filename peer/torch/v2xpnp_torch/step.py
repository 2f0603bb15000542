"""One agent step and one ego fusion step of the peer, on the inputs parity_dump writes."""

import numpy as np
import torch

from . import network as net
from . import post
from .voxel import voxelize


def encode_cloud(xyz, intensity, W, cfg):
    """Voxelize (numpy) and encode one sweep: ([1, C, H, W], (features, coords, num_points))."""
    f, c, n = voxelize(xyz, intensity, cfg)
    bev = net.encode_sweep(torch.from_numpy(f), torch.from_numpy(c), torch.from_numpy(n), W, cfg)
    return bev, (f, c, n)


def agent_step(newest_cloud, older_frames, poses, ages, W, cfg):
    """Voxelize + encode the newest sweep, warp and fuse it with the cached older frames
    ([T-1, C, H, W]), compress. Returns a dict of the intermediate tensors."""
    bev, pillars = encode_cloud(*newest_cloud, W, cfg)
    frames = torch.cat([older_frames, bev], 0)
    t = frames.shape[0]
    frame_mask = torch.ones(1, t, dtype=torch.bool)
    ages_t = torch.as_tensor(np.asarray(ages, dtype=np.float32)).view(1, t)
    aligned, fused, sent = net.agent_fuse_compress(frames, poses, ages_t, frame_mask, W, cfg)
    return {"pillars": pillars, "frames": frames, "aligned": aligned, "fused": fused, "sent": sent}


def received(sent):
    """The 4 agents' maps parity_dump fuses: the ego's own and three made from it."""
    return torch.stack([sent, torch.roll(sent, (3, -5), (2, 3)), torch.flip(sent, (2,)),
                        sent * 0.7 + 0.05], 1)


def ego_step(features, agent_poses, agent_types, mapb, anchor_flat, W, cfg):
    """Decompress + warp + fuse + map + heads, then decode and NMS (numpy)."""
    n = features.shape[1]
    mask = torch.ones(1, n, dtype=torch.bool)
    fused = net.ego_fuse(features, agent_poses, agent_types, mask, mapb, W, cfg)
    cls, reg, traj = net.heads(fused, W, cfg)
    det = post.decode(cls.numpy(), reg.numpy(), traj.numpy(), anchor_flat, cfg)
    return {"fused": fused, "cls": cls, "reg": reg, "traj": traj, "det": det}
