"""Episode videos: an episode's frames as a small MP4 (or a GIF for web pages), success shown.

Frames come as the env renders them, (T, 3, H, W) uint8 RGB, upright. They are scaled up 2x
with nearest-neighbour (exactly the pixels the agent saw, made visible), and get a bar along the
bottom edge, green at the steps where Meta-World reports success and red elsewhere, plus the
word "success" in the top-left corner at those steps.

MP4s use OpenCV's MPEG-4 Part 2 encoder ('mp4v'), which every OpenCV wheel has: a 64-frame
episode at 168x168 is ~100 KB and takes ~15 ms (OpenCV's VP9, the browser-playable alternative it
ships, took 50x longer here; it has no H.264 encoder). They play in VLC, mpv, QuickTime, ffmpeg
and OpenCV, but not inside Chrome or Firefox; GIFs (Pillow, which matplotlib installs) are for
pages that must show the episode inline, such as a Hub model card.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from priorzoo.files import atomic_write

SCALE = 2  # nearest-neighbour upscale of the env's frames
FPS = 20  # half of Meta-World's real time at action repeat 2 (40 agent steps per second)
BAR = 3  # height of the success bar, in the env's pixels
GREEN, RED = (40, 200, 60), (200, 40, 40)


def annotate(frames: np.ndarray, success: np.ndarray) -> np.ndarray:
    """(T, 3, H, W) frames and (T,) success flags -> (T, SCALE*H, SCALE*W, 3) RGB frames to encode."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"expected (T, 3, H, W) uint8 frames, got {frames.shape} {frames.dtype}")
    if len(success) != len(frames):
        raise ValueError(f"{len(success)} success flags for {len(frames)} frames")
    big = frames.transpose(0, 2, 3, 1).repeat(SCALE, axis=1).repeat(SCALE, axis=2)
    big = np.ascontiguousarray(big)
    height = big.shape[1]
    for image, solved in zip(big, np.asarray(success) > 0.5):
        image[height - BAR * SCALE :] = GREEN if solved else RED
        if solved:  # a label in the corner too: a bar alone is easy to miss
            cv2.rectangle(image, (2, 2), (60, 17), GREEN, cv2.FILLED)
            cv2.putText(image, "success", (5, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return big


def write_mp4(path: Path, frames: np.ndarray, success: np.ndarray, fps: int = FPS) -> Path:
    """Write the annotated episode to `path` (.mp4), atomically."""
    images = annotate(frames, success)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = images.shape[1:3]

    def write(tmp: Path) -> None:  # OpenCV picks the container by the suffix, which atomic_write keeps
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"OpenCV cannot write MP4 video to {tmp}")
        try:
            for image in images:
                writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        finally:
            writer.release()

    return atomic_write(path, write)


def write_gif(path: Path, frames: np.ndarray, success: np.ndarray, fps: int = FPS, colors: int = 64) -> Path:
    """Write the annotated episode as a looping GIF (each frame its own `colors` palette), atomically."""
    from PIL import Image

    images = [Image.fromarray(image).quantize(colors) for image in annotate(frames, success)]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, lambda tmp: images[0].save(tmp, save_all=True, append_images=images[1:],
                                                         duration=round(1000 / fps), loop=0))  # fmt: skip


def read_video(path: Path) -> np.ndarray:
    """Every frame of a video file, (T, H, W, 3) uint8 RGB."""
    capture = cv2.VideoCapture(str(path))
    images = []
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                break
            images.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    finally:
        capture.release()
    if not images:
        raise ValueError(f"no frames could be read from {path}")
    return np.stack(images)
