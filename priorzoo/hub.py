"""Publish prior checkpoints to the Hugging Face Hub and pull them back; `hf:` sources in specs.

    publish(folder, "ORG/NAME", revision=None, tag=None, private=False, dry_run=False)
    pull("ORG/NAME", revision=None, out=None) -> (path, commit_sha)
    resolve_hub_source("hf:ORG/NAME@REV") -> (path, commit_sha)

A spec source `hf:ORG/NAME[@REV]` (REV: a branch, tag or commit sha; default `main`) is
downloaded with `snapshot_download` into the Hugging Face cache (HF_HOME / HF_HUB_CACHE), or found
there when offline. The commit it resolved to is recorded in `RESOLVED_SOURCES[source_text]`, so
a benchmark row can report exactly which weights it ran (`pinned_source(text)` gives
`hf:ORG/NAME@<sha>`). Within one process a source is resolved once: every seed of a benchmark
uses the same commit even if the branch moves meanwhile.

The Hub is the one `HF_ENDPOINT` names (read by huggingface_hub at import time, like
`HF_HUB_OFFLINE` and `HF_TOKEN`). Every failure a user can cause or fix (no network, offline and
not cached, missing or refused token, read-only endpoint, repository or revision not found, a
folder that is not a valid checkpoint) is a one-line `UsageError`.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from priorzoo.cards import card_with_section
from priorzoo.checkpoint import CARD_NAME, FILES, file_entries, validate_folder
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
VIDEO_NAME = "replay.gif"  # a policy prior acting alone, shown in its card (a GIF renders on every page)


# ---- names ------------------------------------------------------------------------------------
def check_repo_id(repo_id: str) -> str:
    if not _REPO_ID.match(repo_id or "") or ".." in repo_id or repo_id.endswith((".git", ".")):
        raise UsageError(f"bad Hub repository '{repo_id}': expected ORG/NAME (letters, digits, '-', '_', '.')")
    return repo_id


def parse_repo_ref(text: str) -> tuple[str, str | None]:
    """`ORG/NAME[@REV]` -> (repo_id, revision or None)."""
    repo_id, at, revision = text.partition("@")
    if at and not _REVISION.match(revision):
        raise UsageError(f"bad Hub revision in '{text}': expected ORG/NAME@REV with REV a branch, tag or commit sha")
    return check_repo_id(repo_id), (revision if at else None)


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


def pinned_source(text: str) -> str:
    """`hf:ORG/NAME@<commit sha>` for a source resolved or pinned in this process (else the text)."""
    sha = RESOLVED_SOURCES.get(text) or _PINS.get(text)
    return text if sha is None else f"{PREFIX}{parse_hub_source(text)[0]}@{sha}"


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
    if revision is not None and not _REVISION.match(revision):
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


# ---- publish ----------------------------------------------------------------------------------
@dataclass
class PublishResult:
    repo_id: str
    revision: str  # the branch committed to
    tag: str | None
    files: list[tuple[str, int, str]]  # (name, bytes, sha256), exactly what is (or would be) uploaded
    commit: str | None  # None for a dry run
    dry_run: bool
    url: str | None = None


def plan_lines(folder: Path, repo_id: str, revision: str | None, tag: str | None, private: bool,
               files: list[tuple[str, int, str]]) -> list[str]:  # fmt: skip
    total = sum(size for _, size, _ in files)
    where = f"{repo_id} (branch {revision or 'main'}{', tag ' + tag if tag else ''}, {'private' if private else 'public'})"
    width = max(len(name) for name, _, _ in files)
    lines = [f"{len(files)} files, {total} bytes, from {folder} to {where} on {endpoint()}"]
    lines += [f"  {name:<{width}}  {size:>10}  sha256 {digest}" for name, size, digest in files]
    ignored = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() and
                     p.relative_to(folder).as_posix() not in FILES)  # fmt: skip
    if ignored:
        lines.append(f"  not part of the checkpoint, not uploaded: {', '.join(ignored)}")
    return lines


def stage_video(folder: Path, config: dict, stage: Path) -> Path:
    """Into `stage`: the checkpoint's files, VIDEO_NAME (its policy prior acting alone on its first
    task: episode 0 of the quality meter, seed 0) and a card with a section that shows it."""
    from priorzoo.priors.quality import film_policy
    from priorzoo.tracking.video import write_gif

    task = config["tasks"][0]
    spec = f"policy={config['name']}@{folder.resolve()}"
    episode = film_policy(spec, task, seed=0)
    write_gif(stage / VIDEO_NAME, episode.obs["frame"], episode.success)
    for name in FILES:
        if name != CARD_NAME:
            shutil.copyfile(folder / name, stage / name)
    hit = episode.first_success()
    outcome = f"solved at agent step {hit}" if hit is not None else f"not solved in {len(episode.actions)} steps"
    section = (f"## Acting alone\n\n![policy={config['name']} acting alone on {task}]({VIDEO_NAME})\n\n"
               f"The prior's own actions on {task}, no learning ({outcome}): episode 0 of "
               f"`priorzoo priors eval policy={config['name']}@... --task {task}` (seed 0). The bar turns green "
               "at the steps where Meta-World reports success.\n")  # fmt: skip
    (stage / CARD_NAME).write_text(card_with_section((folder / CARD_NAME).read_text(), section))
    return stage


def publish(
    folder: str | os.PathLike,
    repo: str,
    revision: str | None = None,
    tag: str | None = None,
    private: bool = False,
    dry_run: bool = False,
    token: str | None = None,
    commit_message: str | None = None,
    echo: Callable[[str], None] = print,
    video: bool = True,
) -> PublishResult:
    """Upload a checkpoint folder (validated first) to `repo`, on branch `revision`, optionally tagged.

    Only the checkpoint's own files (config.json, model.safetensors, README.md) are uploaded;
    with `video`, a policy prior's upload also holds VIDEO_NAME, the prior acting alone, and its
    card shows it (`stage_video`: rendered here, a few seconds). `dry_run` prints the exact files,
    sizes and sha256 that would be uploaded and touches nothing (no network). Otherwise:
    create_repo(exist_ok), create_branch if `revision` is not main, upload_folder, create_tag on
    the new commit.
    """
    folder = Path(folder)
    config, files = validate_folder(folder)
    check_repo_id(repo)
    for what, value in (("revision", revision), ("tag", tag)):
        if value is not None and not _REVISION.match(value):
            raise UsageError(f"bad {what} '{value}'")
    with tempfile.TemporaryDirectory(prefix="priorzoo-publish-") as tmp:
        upload = folder
        if video and config["kind"] == "policy":
            upload = stage_video(folder, config, Path(tmp))
            files = file_entries(upload, (*FILES, VIDEO_NAME))
        return _publish(folder, upload, config, files, repo, revision, tag, private, dry_run, token,
                        commit_message, echo)  # fmt: skip


def _publish(folder, upload, config, files, repo, revision, tag, private, dry_run, token, commit_message,
             echo) -> PublishResult:  # fmt: skip
    lines = plan_lines(folder, repo, revision, tag, private, files)
    if dry_run:
        echo("dry run: would upload " + lines[0])
        for line in lines[1:]:
            echo(line)
        echo("nothing uploaded")
        return PublishResult(repo, revision or "main", tag, files, None, True)
    if offline():
        raise UsageError(f"cannot publish to '{repo}': offline mode (HF_HUB_OFFLINE is set); unset it, or use --dry-run")
    from huggingface_hub import HfApi

    api = HfApi(token=token)
    message = commit_message or f"priorzoo: {config['kind']}={config['name']} ({', '.join(config['tasks'])})"
    with hub_errors("publish to", repo, revision):
        api.create_repo(repo, private=private, exist_ok=True)
        if revision not in (None, "main"):
            api.create_branch(repo, branch=revision, exist_ok=True)
        info = api.upload_folder(repo_id=repo, folder_path=upload, revision=revision,
                                 allow_patterns=[name for name, _, _ in files], commit_message=message)  # fmt: skip
        commit = info.oid
        if tag:
            api.create_tag(repo, tag=tag, revision=commit)
    echo("uploaded " + lines[0])
    echo(f"commit {commit}" + (f", tagged {tag}" if tag else ""))
    return PublishResult(repo, revision or "main", tag, files, commit, False, getattr(info, "commit_url", None))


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
