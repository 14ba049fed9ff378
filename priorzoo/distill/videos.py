"""Task videos for distilling a policy prior, from any generator (e.g. a fine-tuned Seer).

A video folder holds one sub-folder per task (the task's name, e.g. `drawer-open`), and in it
one video per PNG folder or mp4 file:

    <root>/<task>/<video_id>/000.png, 001.png, ...   frames in order (numeric file names sort
                                                     numerically, others by name; .jpg also read)
    <root>/<task>/<video_id>.mp4                     every frame of the file

Frames are RGB images of any size; they are resized to 84x84 (area interpolation) when they are
not. They should show the task from the task's camera (`priorzoo tasks`), upright, as the agent
sees it, or the distilled policy learns from views it never meets. A data directory rendered by
`priorzoo distill data` is read as videos too: its `noisy` episodes, whose true actions are then
known, so the pseudo-labels can be scored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from priorzoo.distill.data import MANIFEST, load_episodes
from priorzoo.errors import UsageError
from priorzoo.nets import IMAGE_SIZE
from priorzoo.tasks import get_task

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass
class Video:
    task: str
    name: str
    frames: np.ndarray  # (T, 3, 84, 84) uint8 RGB
    actions: np.ndarray | None = None  # (T-1, 4) true actions, when the video was rendered here
    success: np.ndarray | None = None  # (T,) per-frame ground-truth success, likewise


def load_videos(root: Path, tasks: list[str] | None = None) -> list[Video]:
    """Every video under `root` (of `tasks`, default all found), grouped by task."""
    root = Path(root)
    if (root / MANIFEST).is_file():
        return [Video(ep.task, f"noisy-{ep.index:04d}", ep.frames, ep.actions, ep.success)
                for ep in load_episodes(root, sources=("noisy",), tasks=tasks)]  # fmt: skip
    if not root.is_dir():
        raise UsageError(f"video folder '{root}' not found")
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    for folder in folders:
        get_task(folder.name)  # a folder that is not a task name is a layout mistake: say so
    chosen = [f for f in folders if tasks is None or f.name in tasks]
    if tasks is not None:
        missing = sorted(set(tasks) - {f.name for f in chosen})
        if missing:
            raise UsageError(f"'{root}' has no videos of {', '.join(missing)}")
    videos = []
    for folder in chosen:
        for item in sorted(folder.iterdir()):
            if item.name.startswith("."):  # hidden: e.g. a half-written file (priorzoo.files.atomic_write)
                continue
            if item.is_dir():
                frames = read_image_folder(item)
            elif item.suffix.lower() == ".mp4":
                frames = read_mp4(item)
            else:
                continue
            if len(frames) < 2:
                raise UsageError(f"video '{item}' has {len(frames)} frame(s); at least 2 are needed")
            videos.append(Video(folder.name, item.stem if item.is_file() else item.name, frames))
    if not videos:
        raise UsageError(f"no videos under '{root}' (expected <task>/<id>/000.png ... or <task>/<id>.mp4)")
    return videos


def read_image_folder(folder: Path) -> np.ndarray:
    import cv2

    files = [f for f in folder.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and not f.name.startswith(".")]
    numeric = all(f.stem.isdigit() for f in files)
    files.sort(key=lambda f: (int(f.stem), f.name) if numeric else (0, f.name))
    frames = []
    for f in files:
        img = cv2.imdecode(np.fromfile(f, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise UsageError(f"'{f}' is not a readable image")
        frames.append(to_frame(img))
    return np.stack(frames) if frames else np.zeros((0, 3, IMAGE_SIZE, IMAGE_SIZE), np.uint8)


def read_mp4(file: Path) -> np.ndarray:
    import cv2

    cap = cv2.VideoCapture(str(file))
    if not cap.isOpened():
        raise UsageError(f"'{file}' is not a readable video")
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(to_frame(img))
    cap.release()
    return np.stack(frames) if frames else np.zeros((0, 3, IMAGE_SIZE, IMAGE_SIZE), np.uint8)


def to_frame(bgr: np.ndarray) -> np.ndarray:
    """An OpenCV BGR image (H, W, 3) -> (3, 84, 84) uint8 RGB."""
    import cv2

    if bgr.shape[:2] != (IMAGE_SIZE, IMAGE_SIZE):
        bgr = cv2.resize(bgr, (IMAGE_SIZE, IMAGE_SIZE), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(bgr[..., ::-1].transpose(2, 0, 1))


def video_tasks(videos: list[Video]) -> list[str]:
    """The tasks of a video set in order of appearance: the order of the task one-hot."""
    return list(dict.fromkeys(v.task for v in videos))
