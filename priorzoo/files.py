"""Files read and written safely: whole-file writes (a reader, or a run resumed after a kill,
sees the old file or the new one, never part of one), the format of a torch file from its first
bytes, and strict loading of weights (exact keys and shapes)."""

from __future__ import annotations

import csv
import errno
import io
import os
from collections.abc import Callable, Mapping
from pathlib import Path

import torch
from torch import nn

from priorzoo.errors import UsageError


def atomic_write(path: Path, data: str | bytes | Callable[[Path], None]) -> Path:
    """Write `data` (text, bytes, or a function that writes the file it is given) to a temporary
    file beside `path`, then rename it over `path` (atomic on one filesystem)."""
    path = Path(path)
    # per process (two writers never share one), and with the suffix, for writers that go by it
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        if callable(data):
            data(tmp)
        elif isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
        os.replace(tmp, path)
    except OSError as e:
        if e.errno == errno.ENOSPC:  # name the file meant, not its temporary (the CLI says this in one line)
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise
    finally:
        tmp.unlink(missing_ok=True)
    return path


def save_torch(path: Path, obj: object) -> Path:
    """torch.save `obj` to `path` with atomic_write, serialised in memory first: torch's writer
    reports a full disk (to a path or a file) as a RuntimeError ("unexpected pos"), not ENOSPC."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return atomic_write(path, buffer.getvalue())


def save_tensors(path: Path, tensors: Mapping[str, torch.Tensor], metadata: dict[str, str] | None = None) -> Path:
    """Write `tensors` as safetensors with atomic_write (safetensors' own file writer reports a
    full disk as a SafetensorError, not ENOSPC)."""
    from safetensors.torch import save

    return atomic_write(path, save(dict(tensors), metadata))


def write_csv(path: Path, fields: list[str], rows: list[dict]) -> Path:
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)

    return atomic_write(path, write)


def torch_file_format(file: Path) -> str:
    """'zip' or 'pickle' from a file's first bytes, else a UsageError: bytes that are neither would
    otherwise reach the unpickler and come back as a confusing "unsupported global"."""
    with open(file, "rb") as f:
        head = f.read(4)
    if head == b"PK\x03\x04":  # torch.save's zip archive
        return "zip"
    if head[:1] == b"\x80":  # a bare pickle (torch.save before torch 1.6)
        return "pickle"
    raise UsageError(f"checkpoint '{file}' is not a torch checkpoint (neither a torch.save zip nor a pickle)")


def load_strict(module: nn.Module, tensors: Mapping[str, torch.Tensor], where: str = "checkpoint") -> None:
    """Load `tensors` into `module` only if they are tensors with exactly its keys and shapes;
    otherwise a UsageError naming missing/unexpected keys and shape mismatches."""
    bad = [k for k, v in tensors.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise UsageError(f"{where}: entry {bad[0]} is not a tensor ({len(bad)} such entries)")
    expected = module.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    shapes = sorted(
        f"{k} {tuple(tensors[k].shape)} vs {tuple(expected[k].shape)}"
        for k in set(expected) & set(tensors)
        if tuple(tensors[k].shape) != tuple(expected[k].shape)
    )
    parts = [f"{label} {_few(keys)}" for label, keys in
             (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatch (checkpoint vs module)", shapes))
             if keys]  # fmt: skip
    if parts:
        raise UsageError(f"{where} does not match its architecture ({type(module).__name__}): " + "; ".join(parts))
    module.load_state_dict(tensors)


def _few(keys: list[str], n: int = 6) -> str:
    return ", ".join(keys[:n]) + (f", ... ({len(keys)} in all)" if len(keys) > n else "")
