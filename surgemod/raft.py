"""RAFT optical flow through torch + torchvision, from a local weights file only (never downloaded).

Frames are padded (replicate) to a multiple of 8 as RAFT needs and the flow is cropped back, so
flow vectors keep their pixel scale; nothing is resized (estimator.md §1).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from surgemod.flow import FlowConfig, check_raft_available

__all__ = ["make_raft_engine"]


def make_raft_engine(config: FlowConfig) -> Callable[[np.ndarray, np.ndarray, np.ndarray | None], np.ndarray]:
    """A function (ref_rgb, cur_rgb, init) -> (H, W, 2) float32 px flow; init is ignored by RAFT."""
    check_raft_available(config)
    import torch
    import torch.nn.functional as F
    from torchvision.models.optical_flow import raft_large

    model = raft_large(weights=None, progress=False)
    state = torch.load(str(config.raft_weights), map_location="cpu", weights_only=True)
    model.load_state_dict(state)
    device = torch.device(config.device)
    model = model.eval().to(device)

    def to_tensor(rgb: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float().to(device)
        return t / 127.5 - 1.0  # RAFT expects [-1, 1]

    def run(a: np.ndarray, b: np.ndarray, init: np.ndarray | None) -> np.ndarray:
        h, w = a.shape[:2]
        ph, pw = (-h) % 8, (-w) % 8
        ta = F.pad(to_tensor(a), (0, pw, 0, ph), mode="replicate")
        tb = F.pad(to_tensor(b), (0, pw, 0, ph), mode="replicate")
        with torch.inference_mode():
            flow = model(ta, tb, num_flow_updates=config.raft_iters)[-1]
        return flow[0, :, :h, :w].permute(1, 2, 0).cpu().numpy().astype(np.float32)

    return run
