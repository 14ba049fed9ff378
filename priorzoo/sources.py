"""Checkpoints from the Hugging Face Hub: `hf:` sources in specs, resolved, pinned and pulled.

    pull("ORG/NAME", revision=None, out=None) -> (path, commit_sha)
    resolve_hub_source("hf:ORG/NAME@REV") -> (path, commit_sha)

A spec source `hf:ORG/NAME[@REV]` (REV: a branch, tag or commit sha; default `main`) is
downloaded with `snapshot_download` into the Hugging Face cache (HF_HOME / HF_HUB_CACHE), or found
there when offline. The commit it resolved to is recorded in `RESOLVED_SOURCES[source_text]`, so
a benchmark row can report exactly which weights it ran (`pinned_source(text)` gives
`hf:ORG/NAME@<sha>`). Within one process a source is resolved once: every seed of a benchmark
uses the same commit even if the branch moves meanwhile.

Loading only: the prior registry reads sources through this module, and publishing
(priorzoo.hub) sits above the priors, since it films a policy prior for its card.

The Hub is the one `HF_ENDPOINT` names (read by huggingface_hub at import time, like
`HF_HUB_OFFLINE` and `HF_TOKEN`). Every failure a user can cause or fix (no network, offline and
not cached, missing or refused token, read-only endpoint, repository or revision not found) is a
one-line `UsageError` (`hub_errors`).
"""

from __future__ import annotations

import os
import re
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from priorzoo.checks import writable_dir
from priorzoo.errors import UsageError

PREFIX = "hf:"
_REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$")
_REVISION = re.compile(r"^[^\s@:~^?*\[\\]+$")
_SHA = re.compile(r"^[0-9a-f]{40}$")

RESOLVED_SOURCES: dict[str, str] = {}  # "hf:ORG/NAME@REV" -> the commit sha it resolved to
_RESOLVED_PATHS: dict[str, Path] = {}
# "hf:ORG/NAME@REV" -> the commit this process must load for it, whatever REV names now: a bench
# resolves each source once in its parent and pins it in every worker (`pin_sources`)
_PINS: dict[str, str] = {}


# ---- names ------------------------------------------------------------------------------------
def check_repo_id(repo_id: str) -> str:
    if not _REPO_ID.match(repo_id or "") or ".." in repo_id or repo_id.endswith((".git", ".")):
        raise UsageError(f"bad Hub repository '{repo_id}': expected ORG/NAME (letters, digits, '-', '_', '.')")
    return repo_id


def parse_repo_ref(text: str) -> tuple[str, str | None]:
    """`ORG/NAME[@REV]` -> (repo_id, revision or None)."""
    repo_id, at, revision = text.partition("@")
    if at and not is_revision(revision):
        raise UsageError(f"bad Hub revision in '{text}': expected ORG/NAME@REV with REV a branch, tag or commit sha")
    return check_repo_id(repo_id), (revision if at else None)


def is_revision(text: str) -> bool:
    """A branch, tag or commit sha as a Hub revision may be spelled (no spaces, '@', ':', ...)."""
    return bool(_REVISION.match(text))


def is_hub_source(text: str) -> bool:
    return text.startswith(PREFIX)


def parse_hub_source(text: str) -> tuple[str, str | None]:
    """`hf:ORG/NAME[@REV]` -> (repo_id, revision or None)."""
    if not is_hub_source(text):
        raise UsageError(f"'{text}' is not a Hub source (expected hf:ORG/NAME[@REV])")
    try:
        return parse_repo_ref(text[len(PREFIX) :])
    except UsageError as e:
        raise UsageError(f"bad Hub source '{text}': {e}") from None


def at_commit(text: str, sha: str) -> str:
    """The Hub source `text` at one commit: `hf:ORG/NAME@<sha>`."""
    return f"{PREFIX}{parse_hub_source(text)[0]}@{sha}"


def pinned_source(text: str) -> str:
    """`hf:ORG/NAME@<commit sha>` for a source resolved or pinned in this process (else the text)."""
    sha = RESOLVED_SOURCES.get(text) or _PINS.get(text)
    return text if sha is None else at_commit(text, sha)


def is_commit(revision: str | None) -> bool:
    return revision is not None and bool(_SHA.match(revision))


def pin_sources(pins: dict[str, str]) -> None:
    """From now on, load each source `text` at commit `pins[text]` (resolved once by the caller),
    so that every process of a bench uses the same commit even if the branch moves meanwhile."""
    for text, sha in pins.items():
        if not is_commit(sha):
            raise UsageError(f"pin for '{text}' is not a commit sha: '{sha}'")
        _PINS[text] = sha


def endpoint() -> str:
    from huggingface_hub import constants

    return constants.ENDPOINT


def offline() -> bool:
    from huggingface_hub import constants

    return bool(constants.HF_HUB_OFFLINE)


# ---- pull -------------------------------------------------------------------------------------
def resolve_hub_source(text: str) -> tuple[Path, str]:
    """Download (or find in the cache) a spec's `hf:` source: (snapshot folder, commit sha)."""
    pin = _PINS.get(text)
    if text in _RESOLVED_PATHS and _RESOLVED_PATHS[text].is_dir() and pin in (None, RESOLVED_SOURCES[text]):
        return _RESOLVED_PATHS[text], RESOLVED_SOURCES[text]
    repo_id, revision = parse_hub_source(text)
    path, sha = pull(repo_id, pin or revision)
    RESOLVED_SOURCES[text], _RESOLVED_PATHS[text] = sha, path
    return path, sha


def pull(repo_id: str, revision: str | None = None, out: str | os.PathLike | None = None) -> tuple[Path, str]:
    """Download a repo at a revision; (folder, resolved commit sha).

    The files land in the Hugging Face cache (a second pull of the same commit downloads
    nothing; offline, a cached branch or tag resolves through the cache's refs). With `out`,
    the files are also copied there (plain files, no symlinks) and `out` is returned.
    """
    from huggingface_hub import snapshot_download

    check_repo_id(repo_id)
    if revision is not None and not is_revision(revision):
        raise UsageError(f"bad Hub revision '{revision}'")
    if out is not None:  # before the download: a bad --out must not cost one
        writable_dir(Path(out), "--out folder")
    with hub_errors("pull", repo_id, revision):
        snapshot = Path(snapshot_download(repo_id, revision=revision, library_name="priorzoo"))
    sha = snapshot.name
    if not _SHA.match(sha):  # snapshot folders are named by commit: anything else is a surprise
        raise UsageError(f"could not tell which commit of '{repo_id}' was downloaded ({snapshot})")
    if out is None:
        return snapshot, sha
    out = Path(out)
    for src in sorted(snapshot.rglob("*")):
        if src.is_file():
            dst = out / src.relative_to(snapshot)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)  # follows the cache's symlinks
    return out, sha


# ---- errors -----------------------------------------------------------------------------------
def _connection_errors() -> tuple[type[BaseException], ...]:
    """What 'the network is unreachable' looks like: huggingface_hub 2.x uses httpx2, 1.x httpx,
    0.x requests; whichever are installed."""
    types: list[type[BaseException]] = [ConnectionError, TimeoutError]
    try:
        import httpx2

        types += [httpx2.ConnectError, httpx2.TimeoutException, httpx2.NetworkError]
    except ImportError:
        pass
    try:
        import httpx

        types += [httpx.ConnectError, httpx.TimeoutException, httpx.NetworkError]
    except ImportError:
        pass
    try:
        import requests

        types += [requests.ConnectionError, requests.Timeout]
    except ImportError:
        pass
    return tuple(types)


def _line(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return text[:300] + ("..." if len(text) > 300 else "")


def _status(e: BaseException) -> int | None:
    response = getattr(e, "response", None)
    return getattr(response, "status_code", None)


def _refs(repo_id: str) -> str | None:
    """'branches: main; tags: v1' when the repo can be listed (i.e. it exists), else None."""
    from huggingface_hub import HfApi

    try:
        refs = HfApi().list_repo_refs(repo_id)
    except Exception:
        return None
    branches = ", ".join(r.name for r in refs.branches) or "-"
    tags = ", ".join(r.name for r in refs.tags) or "-"
    return f"branches: {branches}; tags: {tags}"


def translate(e: BaseException, action: str, repo_id: str, revision: str | None) -> UsageError | None:
    """A one-line UsageError for a Hub failure the user can act on; None for anything else."""
    from huggingface_hub import errors as hf

    where = endpoint()
    what = f"'{repo_id}'" + (f" at revision '{revision}'" if revision else "")
    cause = e.__cause__ or e.__context__
    conn = _connection_errors()
    if isinstance(e, hf.OfflineModeIsEnabled):
        return UsageError(f"cannot {action} {what}: offline mode (HF_HUB_OFFLINE is set); unset it to reach {where}")
    if isinstance(e, hf.LocalEntryNotFoundError):
        if isinstance(cause, hf.OfflineModeIsEnabled) or offline():
            return UsageError(f"{what} is not in the local cache and HF_HUB_OFFLINE is set: "
                              f"pull it once online, or unset HF_HUB_OFFLINE")  # fmt: skip
        if isinstance(cause, conn):
            return UsageError(f"cannot reach the Hub at {where} ({_line(cause)}) and {what} is not in the local cache")
        return UsageError(f"cannot {action} {what}: {_line(e)}")
    if isinstance(e, hf.RevisionNotFoundError) or (
        action == "pull" and revision is not None
        and isinstance(e, hf.RepositoryNotFoundError) and not isinstance(e, hf.GatedRepoError)
    ):  # fmt: skip
        # some servers (olah) answer "repository not found" for a bad revision: the repo exists
        # if its refs can be listed
        refs = _refs(repo_id)
        if refs is not None or isinstance(e, hf.RevisionNotFoundError):
            return UsageError(f"revision '{revision}' not found in '{repo_id}' on {where}" + (f" ({refs})" if refs else ""))
    if isinstance(e, hf.GatedRepoError):
        return UsageError(f"'{repo_id}' is gated on {where}: accept its terms on the Hub and set HF_TOKEN")
    if isinstance(e, hf.RepositoryNotFoundError):
        return UsageError(f"repository '{repo_id}' not found on {where} (or it is private and "
                          f"your token cannot read it: set HF_TOKEN)")  # fmt: skip
    if isinstance(e, hf.LocalTokenNotFoundError):
        return UsageError(f"cannot {action} {what}: no Hugging Face token (set HF_TOKEN or run `hf auth login`)")
    status = _status(e) if isinstance(e, hf.HfHubHTTPError) else None
    if status in (401, 403):
        why = "token missing or invalid" if status == 401 else "token refused (read-only token, or not your namespace?)"
        return UsageError(f"cannot {action} {what}: {where} answered {status} ({why}); set HF_TOKEN "
                          f"{'to a write token ' if action.startswith('publish') else ''}or run `hf auth login`")  # fmt: skip
    if status == 405:
        try:
            request = e.response.request
            url = f" {request.method} {request.url}"
        except (AttributeError, RuntimeError):  # httpx raises RuntimeError for an unset request
            url = ""
        return UsageError(f"cannot {action} {what}: the Hub at {where} is read-only (405 Method Not Allowed on{url}); "
                          f"set HF_ENDPOINT to a Hub that accepts uploads")  # fmt: skip
    if status == 409:
        return UsageError(f"cannot {action} {what}: conflict on {where} ({_line(e)})")
    if isinstance(e, conn):
        return UsageError(f"cannot reach the Hub at {where} to {action} {what}: {_line(e)}")
    if isinstance(e, hf.HfHubHTTPError):
        return UsageError(f"cannot {action} {what}: {where} answered {status}: {_line(e)}")
    if isinstance(e, hf.HFValidationError):
        return UsageError(f"cannot {action} {what}: {_line(e)}")
    return None


@contextmanager
def hub_errors(action: str, repo_id: str, revision: str | None = None) -> Iterator[None]:
    """Turn Hub failures inside the block into one-line UsageErrors (see `translate`)."""
    try:
        yield
    except UsageError:
        raise
    except Exception as e:
        error = translate(e, action, repo_id, revision)
        if error is None:
            raise
        raise error from None
