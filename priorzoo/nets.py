"""The networks of the learned priors, all built on the paper's downsample model (appendix A.3).

DownsampleModel   84x84 image(s) -> C x 2 x 2: a stride-2 conv to C planes (42x42), then three
                  stages of 2 residual blocks, each followed by an average pooling:
                  AvgPool(3, 2, pad 1) -> 21x21, AvgPool(5, 3, pad 1) -> 7x7, AvgPool(4, 3) -> 2x2.
                  The paper's size is C = 128 (a 512-d flattened output); `cpu` is C = 32.
                  readout `keypoints` (not the paper's) also returns where each of the C planes
                  of the 21x21 map after the second stage peaks: its spatial soft-argmax
                  (x, y) in [-1, 1], with a learned temperature per plane (Levine et al.'s
                  visuomotor policies): the 2x2 pooling keeps what is in the frame but little
                  of where, which reaching and grasping need. 4C + 2C outputs.
InverseDynamics   rho(o_t, o_{t+1}) -> a_t: both frames stacked on channels (6 x 84 x 84),
                  downsample, flatten, MLP 4C -> 64 -> 64 -> 4. `window` > 2 widens the input
                  to the frames o_{t-w/2+1} .. o_{t+w/2} around the transition (3w channels):
                  Meta-World's hand lags its action, so most of a_t shows in later frames
                  (benchmarks/idm_ceiling.py).
KeypointIDM       the same a_t, read from where the arm is: a locator finds the K = 17 bodies
                  of the Sawyer in each frame (conv-BN-ReLU at 84 and 42 px, dilated to see
                  the whole arm, one heatmap per body, its soft-argmax: sub-pixel (column, row)
                  positions), trained on the sim's own projection of each body
                  (MetaWorldEnv.arm_keypoints); an MLP reads a_t from the bodies' displacements
                  over the window and where they are in its middle frame. Pooling to 2 x 2 keeps
                  no trace of a half-pixel move; these positions do (idm_ceiling.md).
                  `test_shift` s > 0 locates each frame as the mean over it and its 4 copies
                  moved s px left, right, up and down (the moves cancel in the mean): it
                  averages out part of the locator's frame-to-frame jitter, which the
                  displacements read.
OpeningReader     how open the Sawyer's fingers are, in [0, 1] (1: fully open, Meta-World's
                  state[3]), from a CROP x CROP patch of one 84x84 frame around the finger
                  pads (where a KeypointIDM locates them): conv-ReLU at full resolution (the
                  pads span ~6 px open and ~1.5 px closed), two poolings, an MLP, a sigmoid.
                  The gripper labeller beside the IDM (priorzoo.distill.opening): a held
                  grasp shows as closed fingers, not as motion.
TaskConditioned   M(o | task): downsample one frame, flatten, concat the task one-hot,
                  MLP 4C (6C with readout keypoints) + n_tasks -> 64 -> 64 -> out. The
                  distilled policy (out 4) and the success classifier (out 1, a logit) are
                  this network.
GoalEmbedding     phi(o) for in-domain VIP: downsample, flatten, Linear -> D.

Frames enter as uint8 (B, 3, H, W) pixels and are scaled to [0, 1] inside `forward`, so a prior
feeds rendered frames as they are. Residual blocks are MuZero/EfficientZero's (the source of this
downsample model): conv3x3-BN-ReLU-conv3x3-BN, plus the input, ReLU.

Two departures from the appendix's text, both forced: its last linear layer "with ReLU" could not
output negative actions, so action heads end in tanh (actions are in [-1, 1]); and its ReLU after
each pooling is left out because it is an identity there (the blocks before it end in ReLU).
"""

from __future__ import annotations

import torch
from torch import nn

from priorzoo.errors import UsageError

IMAGE_SIZE = 84  # the pooling arithmetic above gives 2x2 only from 84x84
ACTION_DIM = 4
HIDDEN = 64  # the appendix's MLP width
SIZES = {"paper": 128, "cpu": 32, "small": 16}  # planes of the downsample model (or the keypoint locator)
READOUTS = ("pool", "keypoints")  # the downsample model's output: the paper's pooling, or with soft-argmax positions
NETWORKS = ("idm", "policy", "success", "vip", "opening")
CROP = 20  # px: the OpeningReader's patch around the finger pads (their midpoint, at 84x84)


def check_size(size: str) -> int:
    if size not in SIZES:
        raise UsageError(f"unknown size '{size}'; accepted: {', '.join(SIZES)}")
    return SIZES[size]


def check_readout(readout: str) -> str:
    if readout not in READOUTS:
        raise UsageError(f"unknown readout '{readout}'; accepted: {', '.join(READOUTS)}")
    return readout


def check_window(window: int) -> int:
    if window < 2 or window % 2:
        raise UsageError(f"an inverse dynamics window of {window} frames; accepted: an even number >= 2")
    return window


class ResidualBlock(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        return torch.relu(x + self.bn2(self.conv2(y)))


def soft_argmax(maps: torch.Tensor, log_temperature: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) maps -> (B, 2C): each plane's expected (x, y) in [-1, 1] under the softmax of
    its values over the H x W cells, sharpened by exp(log_temperature) (C,)."""
    b, c, h, w = maps.shape
    weights = torch.softmax((maps * log_temperature.exp()[:, None, None]).flatten(2).float(), -1).view(b, c, h, w)
    x = (weights.sum(2) * torch.linspace(-1, 1, w, device=maps.device)).sum(-1)
    y = (weights.sum(3) * torch.linspace(-1, 1, h, device=maps.device)).sum(-1)
    return torch.cat([x, y], 1)


class DownsampleModel(nn.Module):
    def __init__(self, in_channels: int, channels: int, readout: str = "pool") -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, channels, 3, stride=2, padding=1, bias=False)
        self.bn = nn.BatchNorm2d(channels)
        self.stages = nn.ModuleList(nn.Sequential(ResidualBlock(channels), ResidualBlock(channels)) for _ in range(3))
        self.pools = nn.ModuleList([nn.AvgPool2d(3, 2, 1), nn.AvgPool2d(5, 3, 1), nn.AvgPool2d(4, 3)])
        self.readout = check_readout(readout)
        if readout == "keypoints":  # only then: the paper's checkpoints keep their exact keys
            self.log_temperature = nn.Parameter(torch.zeros(channels))
        self.out_dim = channels * 2 * 2 + (2 * channels if readout == "keypoints" else 0)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, in_channels, 84, 84) uint8 or float pixels in [0, 255] -> (B, out_dim)."""
        if frames.shape[-2:] != (IMAGE_SIZE, IMAGE_SIZE):
            raise ValueError(f"the downsample model takes {IMAGE_SIZE}x{IMAGE_SIZE} images, "
                             f"got {tuple(frames.shape[-2:])}")
        x = torch.relu(self.bn(self.conv(frames.float() / 255.0)))
        points = []
        for i, (stage, pool) in enumerate(zip(self.stages, self.pools)):
            x = stage(x)
            if i == 1 and self.readout == "keypoints":  # the 21x21 map
                points.append(soft_argmax(x, self.log_temperature))
            x = pool(x)
        return torch.cat([x.flatten(1), *points], 1)


def mlp_head(in_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(in_dim, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(),
                         nn.Linear(HIDDEN, out_dim))  # fmt: skip


class InverseDynamics(nn.Module):
    def __init__(self, channels: int, window: int = 2) -> None:
        super().__init__()
        self.window = check_window(window)
        self.downsample = DownsampleModel(3 * window, channels)
        self.head = mlp_head(self.downsample.out_dim, ACTION_DIM)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """(B, 3 * window, 84, 84) frames o_{t-window/2+1} .. o_{t+window/2} stacked on channels
        -> (B, 4) a_t in [-1, 1]."""
        return torch.tanh(self.head(self.downsample(windows)))


class KeypointLocator(nn.Module):
    """(B, 3, 84, 84) frames -> (B, K, 2) positions (column, row) in pixels, sub-pixel."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        wide = 2 * channels

        def conv(i: int, o: int, stride: int = 1, dilation: int = 1) -> list[nn.Module]:
            return [nn.Conv2d(i, o, 3, stride, padding=dilation, dilation=dilation, bias=False), nn.BatchNorm2d(o),
                    nn.ReLU()]  # fmt: skip

        # without the normalisation the heatmaps of a 7-layer stack stay flat for hundreds of steps
        self.trunk = nn.Sequential(*conv(3, channels), *conv(channels, channels), *conv(channels, wide, stride=2),
                                   *conv(wide, wide), *conv(wide, wide, dilation=2), *conv(wide, wide, dilation=4),
                                   nn.Conv2d(wide, keypoints, 1))  # 42 x 42 after the stride, a heatmap per body
        cells = IMAGE_SIZE // 2
        self.register_buffer("centres", torch.arange(cells, dtype=torch.float32) * 2 + 0.5, persistent=False)

    def log_heatmaps(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, 84, 84) -> (B, K, 42, 42): log-probabilities of where each body is."""
        if frames.shape[-2:] != (IMAGE_SIZE, IMAGE_SIZE):
            raise ValueError(f"the keypoint locator takes {IMAGE_SIZE}x{IMAGE_SIZE} images, "
                             f"got {tuple(frames.shape[-2:])}")
        # channels_last: ~1.5x faster convolutions on a CPU (oneDNN's native layout), same values
        heat = self.trunk((frames.float() / 255.0).contiguous(memory_format=torch.channels_last)).float()
        return torch.log_softmax(heat.flatten(2), -1).view(heat.shape)

    def expected(self, log_heatmaps: torch.Tensor) -> torch.Tensor:
        """(B, K, 42, 42) log-probabilities -> (B, K, 2) expected (column, row): their soft-argmax."""
        p = log_heatmaps.exp()
        # a 42 x 42 cell's centre, in 84 px coordinates: 2j + 0.5
        return torch.stack([(p.sum(2) * self.centres).sum(-1), (p.sum(3) * self.centres).sum(-1)], -1)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.expected(self.log_heatmaps(frames))

    def target_heatmaps(self, points: torch.Tensor) -> torch.Tensor:
        """(B, K, 2) positions -> (B, K, 42, 42): each split between its 4 nearest cells
        (bilinearly), so that its soft-argmax is the position itself."""
        cells = len(self.centres)
        grid = ((points - 0.5) / 2).clamp(0, cells - 1)  # in cell units
        low = grid.floor().clamp(max=cells - 2)
        frac = grid - low
        col = torch.stack([1 - frac[..., 0], frac[..., 0]], -1)  # (B, K, 2) weights of columns low, low + 1
        row = torch.stack([1 - frac[..., 1], frac[..., 1]], -1)
        target = points.new_zeros(*points.shape[:2], cells, cells)
        for i in (0, 1):
            for j in (0, 1):
                r, c = (low[..., 1] + i).long(), (low[..., 0] + j).long()
                target.view(-1, cells * cells).scatter_add_(
                    1, (r * cells + c).view(-1, 1), (row[..., i] * col[..., j]).reshape(-1, 1))
        return target


def shifted_views(frames: torch.Tensor, shift: int) -> list[torch.Tensor]:
    """(B, C, H, W) frames -> the frames themselves and their content moved `shift` px right, left,
    down and up (the border replicated): moves that cancel in a mean."""
    h, w = frames.shape[-2:]
    padded = nn.functional.pad(frames.float(), (shift,) * 4, mode="replicate")
    moves = ((0, 0), (shift, 0), (-shift, 0), (0, shift), (0, -shift))  # (dx, dy)
    return [padded[..., shift - dy : shift - dy + h, shift - dx : shift - dx + w] for dx, dy in moves]


class KeypointIDM(nn.Module):
    def __init__(self, channels: int, keypoints: int, window: int = 6, test_shift: int = 0) -> None:
        super().__init__()
        self.window, self.keypoints, self.test_shift = check_window(window), keypoints, test_shift
        self.locator = KeypointLocator(channels, keypoints)
        self.head = mlp_head((window - 1) * keypoints * 2 + keypoints * 2, ACTION_DIM)

    def locate(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, 84, 84) -> (B, K, 2): the locator's positions, averaged over `test_shift` views."""
        if not self.test_shift:
            return self.locator(frames)
        views = shifted_views(frames, self.test_shift)  # their moves cancel: no need to move the positions back
        return sum(self.locator(v) for v in views) / len(views)

    def from_points(self, points: torch.Tensor) -> torch.Tensor:
        """(B, window, K, 2) positions over each transition's window -> (B, 4) a_t in [-1, 1]."""
        steps = (points[:, 1:] - points[:, :-1]).flatten(1)  # pixels: about half a pixel per step
        where = points[:, (self.window - 1) // 2].flatten(1) / IMAGE_SIZE - 0.5
        return torch.tanh(self.head(torch.cat([steps, where], 1)))

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """(B, 3 * window, 84, 84), as InverseDynamics takes them -> (B, 4)."""
        b = windows.shape[0]
        points = self.locate(windows.reshape(b * self.window, 3, *windows.shape[-2:]))
        return self.from_points(points.view(b, self.window, self.keypoints, 2))


class OpeningReader(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()

        def conv(i: int, o: int) -> list[nn.Module]:
            return [nn.Conv2d(i, o, 3, padding=1), nn.ReLU()]

        self.trunk = nn.Sequential(*conv(3, channels), *conv(channels, channels), nn.MaxPool2d(2),
                                   *conv(channels, channels), nn.MaxPool2d(2), nn.Flatten())  # fmt: skip
        self.head = mlp_head(channels * (CROP // 4) ** 2, 1)

    def forward(self, crops: torch.Tensor) -> torch.Tensor:
        """(B, 3, CROP, CROP) uint8 patches -> (B,) the fingers' opening in [0, 1]."""
        return torch.sigmoid(self.head(self.trunk(crops.float() / 255.0)).squeeze(1))


class TaskConditioned(nn.Module):
    def __init__(self, channels: int, n_tasks: int, out_dim: int, readout: str = "pool") -> None:
        super().__init__()
        self.n_tasks = n_tasks
        self.downsample = DownsampleModel(3, channels, readout)
        self.head = mlp_head(self.downsample.out_dim + n_tasks, out_dim)

    def forward(self, frames: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
        """(B, 3, 84, 84) frames and (B,) task indices -> (B, out_dim) raw outputs."""
        onehot = nn.functional.one_hot(task_ids.long(), self.n_tasks).float()
        return self.head(torch.cat([self.downsample(frames), onehot], dim=1))


class GoalEmbedding(nn.Module):
    def __init__(self, channels: int, embed_dim: int) -> None:
        super().__init__()
        self.downsample = DownsampleModel(3, channels)
        self.project = nn.Linear(self.downsample.out_dim, embed_dim)

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 3, 84, 84) frames -> (B, D) embeddings."""
        return self.project(self.downsample(frames))


def build_network(arch: dict) -> nn.Module:
    """The network a checkpoint's `arch` describes: {"network": one of NETWORKS, "channels", ...}."""
    network, channels = arch.get("network"), arch.get("channels")
    if network not in NETWORKS or not isinstance(channels, int):
        raise UsageError(f"arch {arch} names no known network ({', '.join(NETWORKS)}) with integer channels")
    if network == "idm" and arch.get("keypoints"):
        return KeypointIDM(channels, int(arch["keypoints"]), int(arch["window"]), int(arch.get("test_shift", 0)))
    if network == "idm":
        return InverseDynamics(channels, int(arch.get("window", 2)))  # checkpoints before windows: 2
    if network == "vip":
        return GoalEmbedding(channels, int(arch["embed_dim"]))
    if network == "opening":
        return OpeningReader(channels)
    return TaskConditioned(channels, int(arch["n_tasks"]), ACTION_DIM if network == "policy" else 1,
                           arch.get("readout", "pool"))  # fmt: skip


def network_of(config: dict) -> nn.Module:
    """`build` for priorzoo.checkpoint.load_prior_checkpoint: the network of a checkpoint config."""
    return build_network(config["arch"])
