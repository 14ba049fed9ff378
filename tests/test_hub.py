"""Hub support: the checkpoint folder (strict safetensors), model cards, publish --dry-run, and a
real local Hub: olah (offline mode) serving a git repository into which the test commits the
saved checkpoint folder, pulled back by id, tag and commit, loaded strictly through the registry
(`value=hubtest-mlp@hf:org/tiny@v1`), then again with HF_HUB_OFFLINE=1 from the cache.

huggingface_hub reads HF_ENDPOINT / HF_HUB_OFFLINE at import time, so everything that talks to a
Hub runs in a subprocess: this file run as a script (`python tests/test_hub.py SCENARIO ...`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from priorzoo.cards import check_cards, render_card, save_prior_checkpoint, sync_cards
from priorzoo.checkpoint import (
    CARD_NAME,
    CONFIG_NAME,
    FILES,
    WEIGHTS_NAME,
    load_prior_checkpoint,
    read_config,
    require_task,  # fmt: skip
)
from priorzoo.errors import UsageError
from priorzoo.paths import SHIPPED_DIR
from priorzoo.priors import registry
from priorzoo.priors.base import ValuePrior

ROOT = Path(__file__).resolve().parents[1]
TEST_PRIOR = "hubtest-mlp"  # a temporary value prior backed by a tiny MLP checkpoint
REPO = "org/tiny"


# ---- a tiny checkpoint-backed test prior --------------------------------------------------------
class TinyValueNet(nn.Module):
    def __init__(self, obs_dim: int = 39, hidden: int = 16) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x).squeeze(-1)


def build_net(config: dict) -> nn.Module:
    return TinyValueNet(**config["arch"])


class TinyValuePrior(ValuePrior):
    needs = frozenset({"state"})

    def __init__(self, task, seed: int, source: Path) -> None:
        super().__init__(task, seed)
        self.net, self.config = load_prior_checkpoint(source, "value", TEST_PRIOR, build_net)
        require_task(self.config, task.name, where=f"checkpoint '{source}'")

    def __call__(self, obs) -> np.ndarray:
        with torch.no_grad():
            return self.net(torch.as_tensor(np.asarray(obs["state"], np.float32))).numpy()


def register_test_prior() -> None:
    if ("value", TEST_PRIOR) not in registry._REGISTRY:
        registry.register_prior("value", TEST_PRIOR, "test only: a tiny MLP value", checkpoint=True)(TinyValuePrior)


def prior_config(**overrides) -> dict:
    cfg = dict(kind="value", name=TEST_PRIOR, arch={"obs_dim": 39, "hidden": 16}, tasks=["drawer-close"],
               train_command="python -m priorzoo.cli distill --task drawer-close --seed 1",
               metrics={"value_spearman": 0.75}, task_metrics={"drawer-close": {"value_goal_above_start": 0.9}},
               hub_repo=REPO)  # fmt: skip
    return {**cfg, **overrides}


def make_checkpoint(folder: Path, seed: int = 0, **overrides) -> nn.Module:
    torch.manual_seed(seed)
    net = TinyValueNet()
    save_prior_checkpoint(folder, net, prior_config(**overrides))
    return net


def file_digests(folder: Path) -> dict[str, str]:
    return {f: hashlib.sha256((folder / f).read_bytes()).hexdigest() for f in FILES}


@pytest.fixture
def test_prior():
    register_test_prior()
    yield TEST_PRIOR
    registry._REGISTRY.pop(("value", TEST_PRIOR), None)


# ---- the checkpoint folder ----------------------------------------------------------------------
def test_save_load_roundtrip_strict(tmp_path, test_prior, task):
    states = np.random.default_rng(0).normal(size=(16, 39)).astype(np.float32)
    net = make_checkpoint(tmp_path / "ck")
    assert sorted(p.name for p in (tmp_path / "ck").iterdir()) == sorted(FILES)
    cfg = json.loads((tmp_path / "ck" / CONFIG_NAME).read_text())
    assert cfg["format"] == "priorzoo-prior" and cfg["format_version"] == 1
    assert {"kind", "name", "arch", "tasks", "train_command", "metrics"} <= set(cfg)
    loaded, cfg2 = load_prior_checkpoint(tmp_path / "ck", "value", TEST_PRIOR, build_net)
    assert cfg2 == cfg and not loaded.training
    for (k, a), (k2, b) in zip(net.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    # end to end through the registry, from a local folder
    prior = registry.build_prior(f"value={TEST_PRIOR}@{tmp_path / 'ck'}", task, seed=0)
    with torch.no_grad():
        np.testing.assert_array_equal(prior({"state": states}), net(torch.as_tensor(states, dtype=torch.float32)).numpy())
    # saving again gives the same bytes (what is published is reproducible)
    before = file_digests(tmp_path / "ck")
    make_checkpoint(tmp_path / "ck")
    assert file_digests(tmp_path / "ck") == before


def test_load_refusals(tmp_path, test_prior):
    from priorzoo.tasks import get_task

    net = make_checkpoint(tmp_path / "ck")
    with pytest.raises(UsageError, match="is a value prior .*not a success prior"):
        load_prior_checkpoint(tmp_path / "ck", "success", None, build_net)
    with pytest.raises(UsageError, match="not 'distilled'"):
        load_prior_checkpoint(tmp_path / "ck", "value", "distilled", build_net)
    with pytest.raises(UsageError, match="trained for drawer-close, not drawer-open"):
        registry.build_prior(f"value={TEST_PRIOR}@{tmp_path / 'ck'}", get_task("drawer-open"), seed=0)
    # mismatched keys and shapes are named
    named = r"missing keys body\.3\.bias, body\.3\.weight; .*shape mismatch.* body\.0\.weight \(16, 39\) vs \(8, 39\)"
    with pytest.raises(UsageError, match=named):
        load_prior_checkpoint(tmp_path / "ck", "value", None, lambda c: _Bigger())
    with pytest.raises(UsageError, match=r"unexpected keys body\.2\.bias, body\.2\.weight"):
        load_prior_checkpoint(tmp_path / "ck", "value", None, lambda c: _Truncated())
    # a pickle where safetensors is expected: never unpickled
    torch.save(net.state_dict(), tmp_path / "ck" / WEIGHTS_NAME)
    with pytest.raises(UsageError, match="is a pickle, not safetensors"):
        load_prior_checkpoint(tmp_path / "ck", "value", None, build_net)
    (tmp_path / "ck" / WEIGHTS_NAME).rename(tmp_path / "ck" / "pytorch_model.bin")
    with pytest.raises(UsageError, match=r"holds pickled weights \(pytorch_model.bin\)"):
        load_prior_checkpoint(tmp_path / "ck", "value", None, build_net)
    with pytest.raises(UsageError, match="is a pickle"):
        load_prior_checkpoint(tmp_path / "ck" / "pytorch_model.bin", "value", None, build_net)
    (tmp_path / "ck" / WEIGHTS_NAME).write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not json")
    with pytest.raises(UsageError, match="not a valid safetensors file"):
        load_prior_checkpoint(tmp_path / "ck", "value", None, build_net)
    # bad configs
    with pytest.raises(UsageError, match="missing field"):
        save_prior_checkpoint(tmp_path / "bad", net, {"kind": "value", "name": "x"})
    with pytest.raises(UsageError, match="not a finite number"):
        save_prior_checkpoint(tmp_path / "bad", net, prior_config(metrics={"x": float("nan")}))
    with pytest.raises(UsageError, match="not a prior checkpoint folder"):
        load_prior_checkpoint(tmp_path, "value", None, build_net)


class _Bigger(TinyValueNet):
    def __init__(self) -> None:
        super().__init__(hidden=8)
        self.body.append(nn.Linear(1, 1))


class _Truncated(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(39, 16))


# ---- model cards --------------------------------------------------------------------------------
def test_card_metadata_parses_with_huggingface_hub():
    from huggingface_hub import ModelCard

    cfg = prior_config()
    card = ModelCard(render_card(cfg))
    data = card.data.to_dict()
    assert data["library_name"] == "priorzoo" and data["license"] == "mit"
    assert {"reinforcement-learning", "robotics", "metaworld", "value-prior"} <= set(data["tags"])
    assert data["metaworld_tasks"] == ["drawer-close"]
    results = {(r.dataset_type, r.metric_type): r.metric_value for r in card.data.eval_results}
    assert results == {("metaworld", "value_spearman"): 0.75, ("metaworld/drawer-close", "value_goal_above_start"): 0.9}
    assert card.data.model_name == REPO
    assert cfg["train_command"] in card.text
    assert f"priorzoo bench --prior value={TEST_PRIOR}@hf:{REPO}@REV" in card.text
    assert render_card(cfg) == render_card(json.loads(json.dumps(cfg)))  # deterministic
    lic = ModelCard(render_card(prior_config(license="cc-by-nc-4.0", metrics={}, task_metrics={}))).data
    assert lic.license == "cc-by-nc-4.0" and not lic.eval_results


def test_sync_cards_and_check(tmp_path):
    root, cards = tmp_path / "checkpoints", tmp_path / "model_cards"
    make_checkpoint(root / "a")
    make_checkpoint(root / "sub" / "b", seed=1, tasks=["drawer-open"], hub_repo="org/b")
    (root / "junk").mkdir()
    (root / "junk" / CONFIG_NAME).write_text('{"not": "ours"}')
    problems = check_cards(root, cards)
    assert len(problems) == 2 and all("missing" in p for p in problems)  # the READMEs save wrote are current
    written = sync_cards(root, cards)
    assert sorted(p.name for p in written) == ["a.md", "b.md"]
    assert check_cards(root, cards) == [] and sync_cards(root, cards) == []
    assert (cards / "b.md").read_text() == (root / "sub" / "b" / CARD_NAME).read_text()
    # a config changed without regenerating the cards is caught
    cfg = read_config(root / "a")
    cfg["metrics"]["value_spearman"] = 0.5
    (root / "a" / CONFIG_NAME).write_text(json.dumps(cfg))
    problems = check_cards(root, cards)
    assert len(problems) == 2 and all("out of date" in p for p in problems)
    sync_cards(root, cards)
    assert check_cards(root, cards) == []
    assert "| value_spearman | 0.5 |" in (cards / "a.md").read_text()


def test_shipped_model_cards_are_up_to_date():
    """Every checkpoint shipped under priorzoo/shipped/ has its card regenerated (`priorzoo cards`)."""
    assert check_cards(SHIPPED_DIR, ROOT / "model_cards") == []


# ---- publish --dry-run ------------------------------------------------------------------------
def test_dry_run_lists_exactly_the_saved_folder(tmp_path, capsys, monkeypatch):
    import huggingface_hub

    from priorzoo.hub import publish

    class NoNetwork:
        def __init__(self, *a, **k):
            raise AssertionError("a dry run must not talk to the Hub")

    monkeypatch.setattr(huggingface_hub, "HfApi", NoNetwork)
    make_checkpoint(tmp_path / "ck")
    (tmp_path / "ck" / "notes.txt").write_text("not part of it")
    result = publish(tmp_path / "ck", REPO, tag="v1", dry_run=True)
    out = capsys.readouterr().out
    digests = file_digests(tmp_path / "ck")
    assert [f for f, _, _ in result.files] == list(FILES) and result.commit is None
    for name, size, digest in result.files:
        assert digest == digests[name] and size == (tmp_path / "ck" / name).stat().st_size
        assert f"{name}" in out and f"{size}" in out and f"sha256 {digest}" in out
    assert "not uploaded: notes.txt" in out and "nothing uploaded" in out
    assert f"{len(FILES)} files, {sum(s for _, s, _ in result.files)} bytes" in out
    with pytest.raises(UsageError, match="bad Hub repository"):
        publish(tmp_path / "ck", "no-slash", dry_run=True)
    # an incomplete or invalid folder is refused before anything else
    (tmp_path / "ck" / CARD_NAME).unlink()
    with pytest.raises(UsageError, match="incomplete: no README.md"):
        publish(tmp_path / "ck", REPO, dry_run=True)
    (tmp_path / "ck" / CARD_NAME).write_text("---\nlicense: mit\n---\nno library\n")
    with pytest.raises(UsageError, match="library_name: priorzoo"):
        publish(tmp_path / "ck", REPO, dry_run=True)


def test_publish_puts_a_policy_prior_acting_alone_into_its_card(tmp_path, monkeypatch):
    """A policy prior's upload: its three files, replay.gif (the prior's episode, filmed by
    `film_policy`: a stand-in here) and a card with a section showing it; the folder itself is
    left as it was. `video=False`, or a prior of another kind: the three files only."""
    from types import SimpleNamespace

    import huggingface_hub
    from PIL import Image

    import priorzoo.priors.filming as filming
    from priorzoo import hub
    from priorzoo.checkpoint import check_card
    from priorzoo.priors.quality import Episode

    folder = tmp_path / "ck"
    shutil.copytree(SHIPPED_DIR / "distilled-cpu", folder)
    before = file_digests(folder)
    filmed = []

    def film(spec, task, seed=0, envs=None):
        filmed.append((spec, task, seed))
        frames = np.random.default_rng(0).integers(0, 255, (5, 3, 84, 84), dtype=np.uint8)
        obs = {"state": np.zeros((5, 39), np.float32), "success": np.array([0, 0, 0, 1, 1], np.float32), "frame": frames}
        return Episode(obs, np.zeros((4, 4), np.float32), np.zeros(5))

    uploads = []

    class FakeApi:
        def __init__(self, token=None):
            pass

        def create_repo(self, *args, **kwargs):
            pass

        def upload_folder(self, repo_id, folder_path, revision, allow_patterns, commit_message):
            uploads.append({name: (Path(folder_path) / name).read_bytes() for name in allow_patterns})
            return SimpleNamespace(oid="c" * 40, commit_url=None)

    monkeypatch.setattr(filming, "film_policy", film)
    monkeypatch.setattr(huggingface_hub, "HfApi", FakeApi)
    monkeypatch.setattr(hub, "offline", lambda: False)
    dry = hub.publish(folder, REPO, dry_run=True, echo=lambda line: None)
    result = hub.publish(folder, REPO, echo=lambda line: None)
    task = read_config(folder)["tasks"][0]
    assert filmed == [(f"policy=distilled@{folder.resolve()}", task, 0)] * 2
    assert [f for f, _, _ in result.files] == [*FILES, hub.VIDEO_NAME] and dry.files == result.files
    (sent,) = uploads
    assert list(sent) == [*FILES, hub.VIDEO_NAME]
    assert {f: hashlib.sha256(sent[f]).hexdigest() for f in sent} == {f: d for f, _, d in result.files}
    (tmp_path / "card.md").write_bytes(sent[CARD_NAME])
    check_card(tmp_path / "card.md")  # still a valid card
    card = sent[CARD_NAME].decode()
    assert card.index("## Acting alone") < card.index("## Usage")
    assert f"![policy=distilled acting alone on {task}](replay.gif)" in card and "solved at agent step 3" in card
    assert card.replace(card[card.index("## Acting alone") : card.index("## Usage")], "") == \
        (folder / CARD_NAME).read_text()  # the section is all that changed  # fmt: skip
    (tmp_path / "replay.gif").write_bytes(sent[hub.VIDEO_NAME])
    with Image.open(tmp_path / "replay.gif") as gif:
        assert gif.n_frames == 5 and gif.size == (168, 168)
    assert file_digests(folder) == before and not (folder / hub.VIDEO_NAME).exists()
    assert [f for f, _, _ in hub.publish(folder, REPO, dry_run=True, video=False, echo=lambda line: None).files] == list(FILES)
    assert len(filmed) == 2


def test_publish_dry_run_films_the_shipped_policy_prior():
    """The real thing, in a process of its own (it renders): the distilled prior acting alone."""
    from conftest import run_cli

    res = run_cli("publish", str(SHIPPED_DIR / "distilled-cpu"), "--repo", REPO, "--dry-run", timeout=180)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "would upload 4 files" in res.stdout, res.stdout
    size = int(re.search(r"replay\.gif\s+(\d+)\s+sha256", res.stdout).group(1))
    assert 20_000 < size < 400_000, size


def test_hub_source_grammar():
    from priorzoo.sources import parse_hub_source, parse_repo_ref, pinned_source

    assert parse_hub_source("hf:org/name") == ("org/name", None)
    assert parse_hub_source("hf:my-org/prior.v2@v1.0") == ("my-org/prior.v2", "v1.0")
    assert parse_repo_ref("org/name@" + "a" * 40) == ("org/name", "a" * 40)
    for bad in ("hf:", "hf:name", "hf:org/name@", "hf:org/na me", "hf:/x", "hf:org/name@a@b", "org/name"):
        with pytest.raises(UsageError):
            parse_hub_source(bad)
    assert pinned_source("hf:org/never-resolved") == "hf:org/never-resolved"


def test_hub_errors_are_one_line_usage_errors():
    """What huggingface_hub raises (2.x: httpx2; older: httpx, requests) becomes one line."""
    httpx2 = pytest.importorskip("httpx2", reason="huggingface_hub 2.x raises httpx2 errors")
    from huggingface_hub import errors as hf

    from priorzoo.sources import translate

    def http(status: int, cls=hf.HfHubHTTPError):
        response = httpx2.Response(status, request=httpx2.Request("POST", "https://hub.test/api/repos/create"))
        return cls(f"{status} Client Error.\n\nsome detail", response=response)

    cases = [
        ("token missing or invalid", http(401)),
        ("token refused", http(403)),
        ("read-only (405 Method Not Allowed on POST https://hub.test/api/repos/create)", http(405)),
        ("conflict", http(409)),
        ("answered 500", http(500)),
        ("repository 'org/x' not found", http(401, hf.RepositoryNotFoundError)),
        ("is gated", http(401, hf.GatedRepoError)),
        ("no Hugging Face token", hf.LocalTokenNotFoundError("no token")),
        ("cannot reach the Hub", httpx2.ConnectError("[Errno 111] Connection refused")),
        ("cannot reach the Hub", httpx2.ConnectTimeout("timed out")),
        ("offline mode (HF_HUB_OFFLINE is set)", hf.OfflineModeIsEnabled("offline")),
    ]
    for mod, name in (("httpx", "ConnectError"), ("requests", "ConnectionError")):
        try:
            cases.append(("cannot reach the Hub", getattr(__import__(mod), name)("down")))
        except ImportError:
            pass
    for expected, error in cases:
        message = str(translate(error, "publish to", "org/x", None))
        assert expected in message and "\n" not in message, (expected, message)
    assert translate(ValueError("a bug"), "pull", "org/x", None) is None  # not a user error: raised as is


def test_cards_command(tmp_path):
    import typer
    from typer.testing import CliRunner

    from priorzoo.hub_cli import cards

    app = typer.Typer()
    app.command()(cards)
    app.command("noop")(lambda: None)  # more than one command: typer then expects the name
    make_checkpoint(tmp_path / "ck" / "a")
    args = ["cards", "--checkpoints", str(tmp_path / "ck"), "--cards", str(tmp_path / "mc")]
    result = CliRunner().invoke(app, [*args, "--check"])
    assert result.exit_code == 1 and "1 cards out of date" in result.output
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0 and "wrote" in result.output and (tmp_path / "mc" / "a.md").is_file()
    assert CliRunner().invoke(app, [*args, "--check"]).exit_code == 0


# ---- a real local Hub (olah) ------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _git(repo: Path, *args: str) -> str:
    cmd = ["git", "-C", str(repo), "-c", "user.name=priorzoo-test", "-c", "user.email=test@priorzoo", *args]
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip()


def hub_env(home: Path, endpoint: str | None, offline: bool = False) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HF_", "HUGGING_FACE_"))}
    env.update(HF_HOME=str(home), HF_HUB_DISABLE_TELEMETRY="1", HF_HUB_DISABLE_PROGRESS_BARS="1",
               HF_HUB_DISABLE_IMPLICIT_TOKEN="1", PYTHONWARNINGS="ignore", OMP_NUM_THREADS="1")  # fmt: skip
    env.setdefault("MUJOCO_GL", "egl")
    if endpoint:
        env["HF_ENDPOINT"] = endpoint
    if offline:
        env["HF_HUB_OFFLINE"] = "1"
    return env


def run_scenario(env: dict, *args: str, timeout: float = 150) -> dict:
    proc = subprocess.run([sys.executable, __file__, *args], env=env, cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, f"scenario {args[0]} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return json.loads(lines[-1][len("RESULT ") :])


@pytest.fixture(scope="module")
def olah_hub(tmp_path_factory):
    """olah on 127.0.0.1 in offline mode, serving mirrors/models/org/tiny: a git repo whose tag v1
    is the saved checkpoint folder v1 and whose main is a second save (v2)."""
    pytest.importorskip("olah", reason="needs olah (pip install olah) for a local Hub")
    if shutil.which("git") is None:
        pytest.skip("needs git for olah's mirror repositories")
    base = tmp_path_factory.mktemp("olah")
    folders = {v: base / "saved" / v for v in ("v1", "v2")}
    for seed, (version, folder) in enumerate(folders.items()):
        make_checkpoint(folder, seed=seed)
    repo = base / "mirrors" / "models" / REPO
    repo.mkdir(parents=True)
    _git(repo, "init", "-q", "-b", "main")
    shas = {}
    for version, folder in folders.items():  # "publish" = commit the saved folder as is
        for f in FILES:
            shutil.copyfile(folder / f, repo / f)
        _git(repo, "add", *FILES)
        _git(repo, "commit", "-q", "-m", f"priorzoo checkpoint {version}")
        _git(repo, "tag", version)
        shas[version] = _git(repo, "rev-parse", "HEAD")
    port = _free_port()
    config = base / "olah.toml"
    config.write_text(
        "[basic]\n"
        f'host = "127.0.0.1"\nport = {port}\n'
        f'repos-path = "{base / "repos"}"\n'  # olah's own cache (unused offline)
        f'mirrors-path = ["{base / "mirrors"}"]\n'  # mirrors-path/models/ORG/NAME = a git repo
        "[accessibility]\noffline = true\n"  # never contact huggingface.co
    )
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HF_", "HUGGING_FACE_"))}
    log = open(base / "olah.out", "w")
    server = subprocess.Popen([sys.executable, "-m", "olah.server", "-c", str(config), "--log-path", str(base / "logs")],
                              cwd=base, env=env, stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with urllib.request.urlopen(f"{url}/api/models/{REPO}/revision/main", timeout=2) as r:
                    if json.load(r)["sha"] == shas["v2"]:
                        break
            except OSError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"olah did not start: {(base / 'olah.out').read_text()[-2000:]}")
            time.sleep(0.3)
        yield dict(url=url, shas=shas, folders={k: str(v) for k, v in folders.items()}, base=base)
    finally:
        server.terminate()
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            server.kill()
        log.close()


def test_local_hub_pull_load_offline_and_errors(olah_hub):
    home, shas = olah_hub["base"] / "hf", olah_hub["shas"]
    args = [json.dumps({**olah_hub, "base": str(olah_hub["base"])})]
    on = run_scenario(hub_env(home, olah_hub["url"]), "online", *args)
    # by id (main), by tag, by commit sha: the commit each revision names
    assert on["pull_main"] == shas["v2"] and on["pull_v1"] == shas["v1"] and on["pull_sha"] == shas["v1"]
    assert on["weights_equal"] == {"main": True, "v1": True, "sha": True, "out": True}
    # what was published is, byte for byte, the folder save produced (and a dry run lists)
    assert on["digests_v1"] == file_digests(Path(olah_hub["folders"]["v1"]))
    assert on["out_files"] == sorted(FILES)
    assert on["registry"] == {"resolved": shas["v1"], "pinned": f"hf:{REPO}@{shas['v1']}", "values_equal": True}
    assert on["card"] == {"library_name": "priorzoo", "value_spearman": 0.75}
    # a bench resolves `@main` once, in its parent: the branch moved (to v1) before any worker
    # started, yet every run recorded, and loaded, the commit main named at the start (v2)
    bench = on["bench"]
    assert bench["failed"] == 0 and bench["moved_to"] == shas["v1"], bench
    assert bench["run_json"] == [{"value": f"hf:{REPO}@{shas['v2']}"}] * 2, bench
    assert bench["rows"] == [json.dumps({"value": f"hf:{REPO}@{shas['v2']}"})], bench
    assert bench["loaded"] == [["v2"], ["v2"]], bench
    err = on["errors"]
    assert err["revision"].startswith(f"revision 'nope' not found in '{REPO}'") and "tags: v1, v2" in err["revision"]
    assert err["repo"].startswith("repository 'org/missing' not found")
    assert "read-only (405 Method Not Allowed" in err["publish"] and "HF_ENDPOINT" in err["publish"]
    assert "is a value prior" in err["kind"] and "not a success prior" in err["kind"]
    assert on["cli"]["pull_missing"]["code"] == 2 and on["cli"]["pull_missing"]["stderr"].count("\n") == 1
    assert on["cli"]["pull_ok"]["code"] == 0 and shas["v1"] in on["cli"]["pull_ok"]["stdout"]
    assert on["cli"]["publish_405"]["code"] == 2 and "405" in on["cli"]["publish_405"]["stderr"]
    assert all("\n" not in message for message in err.values())

    off = run_scenario(hub_env(home, olah_hub["url"], offline=True), "offline", *args)
    assert off["pull_v1"] == shas["v1"] and off["pull_sha"] == shas["v1"] and off["weights_equal"]
    assert off["registry"] == {"resolved": shas["v1"], "values_equal": True}
    assert "not in the local cache and HF_HUB_OFFLINE is set" in off["errors"]["not_cached"]
    assert "offline mode (HF_HUB_OFFLINE is set)" in off["errors"]["publish"]
    assert off["cli_code"] == 2

    closed = f"http://127.0.0.1:{_free_port()}"  # nothing listens there: no network
    net = run_scenario(hub_env(home, closed), "nonet", *args)
    assert net["cached_v1"] == shas["v1"]  # a cached tag still resolves, like huggingface_hub does
    assert net["errors"]["pull"].startswith(f"cannot reach the Hub at {closed}") and "not in the local cache" in net["errors"]["pull"]
    assert net["errors"]["publish"].startswith(f"cannot reach the Hub at {closed}")


# ---- the real Hub ---------------------------------------------------------------------------------
def _hub_reachable() -> bool:
    try:
        socket.create_connection(("huggingface.co", 443), timeout=3).close()
        return True
    except OSError:
        return False


@pytest.mark.skipif(not os.environ.get("HF_TOKEN"), reason="needs HF_TOKEN (a write token) and network")
def test_publish_to_the_real_hub(tmp_path):
    if not _hub_reachable():
        pytest.skip("huggingface.co is not reachable")
    make_checkpoint(tmp_path / "ck")
    env = {**hub_env(tmp_path / "hf", None), "HF_TOKEN": os.environ["HF_TOKEN"]}
    env.pop("HF_HUB_DISABLE_IMPLICIT_TOKEN")  # the test repo is private: reads need the token too
    out = run_scenario(env, "realhub", json.dumps({"folder": str(tmp_path / "ck")}), timeout=300)
    assert out["pulled"] == out["commit"] and out["weights_equal"] and out["digests"] == file_digests(tmp_path / "ck")


# ---- the subprocess scenarios -------------------------------------------------------------------
def _weights_equal(folder: Path, expected_folder: str) -> bool:
    from safetensors.torch import load_file

    net, _ = load_prior_checkpoint(folder, "value", TEST_PRIOR, build_net)
    want = load_file(str(Path(expected_folder) / WEIGHTS_NAME))
    got = net.state_dict()
    return set(got) == set(want) and all(torch.equal(got[k], want[k]) for k in want)


def _error(fn) -> str:
    try:
        fn()
    except UsageError as e:
        return str(e)
    raise AssertionError("expected a UsageError")


def _cli(*argv: str) -> dict:
    """`priorzoo ARGV` through cli.main, with the hub commands registered the way cli.py will."""
    import contextlib
    import io

    from priorzoo import cli, hub_cli

    if "pull" not in {c.name or c.callback.__name__ for c in cli.app.registered_commands}:
        for command in (hub_cli.publish, hub_cli.pull, hub_cli.cards):
            cli.app.command()(command)
    out, err = io.StringIO(), io.StringIO()
    sys.argv = ["priorzoo", *argv]
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            cli.main()
        except SystemExit as e:
            code = e.code
    return {"code": code, "stdout": out.getvalue(), "stderr": err.getvalue()}


def _values(spec: str, folder: str) -> tuple[bool, object]:
    from priorzoo.tasks import get_task

    task = get_task("drawer-close")
    states = np.random.default_rng(0).normal(size=(8, 39)).astype(np.float32)
    hub = registry.build_prior(spec, task, seed=0)
    local = registry.build_prior(f"value={TEST_PRIOR}@{folder}", task, seed=0)
    return bool(np.array_equal(hub({"state": states}), local({"state": states}))), hub


def _bench_through_the_pool(ctx: dict, root: Path) -> dict:
    """Two tiny runs with `value=...@hf:org/tiny@main` through the real local (spawn) pool; the
    branch moves to another commit right after the bench resolved it, before any worker starts.
    Every run must record, and load, the commit main named when the bench started."""
    from priorzoo import sources
    from priorzoo.bench.executors import execute
    from priorzoo.bench.store import collect
    from priorzoo.bench.suite import RunSpec
    from priorzoo.config import make_config

    shas, mirror = ctx["shas"], Path(ctx["base"]) / "mirrors" / "models" / REPO
    priors = ("policy=discretized", f"value={TEST_PRIOR}@hf:{REPO}@main", "success=env")
    runs = [RunSpec("hubpool", "drawer-close", "FAC", seed,
                    make_config("drawer-close", obs="state", priors=priors, seed=seed, frames=250,
                                eval_every_frames=250, checkpoint_every_frames=250, eval_episodes=1,
                                hidden_dim=16, batch_size=8))
            for seed in (1, 2)]  # fmt: skip
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)
        if "-> commit" in line:  # resolved by the bench: now the branch moves
            _git(mirror, "update-ref", "refs/heads/main", shas["v1"])

    try:
        failed = execute(runs, root, workers=1, log=log)
        moved_to = sources.pull(REPO, "main")[1]
    finally:
        _git(mirror, "update-ref", "refs/heads/main", shas["v2"])
    nets = {v: load_prior_checkpoint(Path(ctx["folders"][v]), "value", TEST_PRIOR, build_net)[0] for v in ("v1", "v2")}
    loaded = []
    for run in runs:
        episode = np.load(sorted((run.directory(root) / "replay").glob("*.npz"))[0])
        with torch.no_grad():
            values = {v: net(torch.as_tensor(episode["state"])).numpy() for v, net in nets.items()}
        loaded.append([v for v, out in values.items() if np.allclose(out, episode["prior_value"], atol=1e-6)])
    return {
        "failed": failed, "moved_to": moved_to, "loaded": loaded, "log": lines,
        "run_json": [json.loads((r.directory(root) / "run.json").read_text())["sources"] for r in runs],
        "rows": sorted({s for s in collect(root).sources}),
    }  # fmt: skip


def scenario_online(ctx: dict) -> dict:
    from huggingface_hub import ModelCard

    from priorzoo import hub, sources

    shas, folders = ctx["shas"], ctx["folders"]
    main_path, main_sha = sources.pull(REPO)
    v1_path, v1_sha = sources.pull(REPO, "v1")
    sha_path, sha_sha = sources.pull(REPO, shas["v1"])
    out_path, _ = sources.pull(REPO, "v1", out=Path(ctx["base"]) / "pulled")
    source = f"hf:{REPO}@v1"
    equal, _ = _values(f"value={TEST_PRIOR}@{source}", folders["v1"])
    card = ModelCard.load(REPO)  # from the Hub (main)
    bench = _bench_through_the_pool(ctx, Path(ctx["base"]) / "bench")
    errors = {
        "revision": _error(lambda: sources.pull(REPO, "nope")),
        "repo": _error(lambda: sources.pull("org/missing")),
        "publish": _error(lambda: hub.publish(folders["v1"], "org/new", tag="v3")),
        "kind": _error(lambda: load_prior_checkpoint(v1_path, "success", None, build_net)),
    }
    return {
        "pull_main": main_sha, "pull_v1": v1_sha, "pull_sha": sha_sha,
        "weights_equal": {"main": _weights_equal(main_path, folders["v2"]), "v1": _weights_equal(v1_path, folders["v1"]),
                          "sha": _weights_equal(sha_path, folders["v1"]), "out": _weights_equal(out_path, folders["v1"])},
        "digests_v1": file_digests(v1_path),
        "out_files": sorted(p.name for p in out_path.iterdir() if p.is_file() and not p.is_symlink()),
        "registry": {"resolved": sources.RESOLVED_SOURCES[source], "pinned": sources.pinned_source(source), "values_equal": equal},
        "card": {"library_name": card.data.library_name,
                 "value_spearman": {r.metric_type: r.metric_value for r in card.data.eval_results}["value_spearman"]},
        "errors": errors,
        "bench": bench,
        "cli": {"pull_missing": _cli("pull", "org/missing"), "pull_ok": _cli("pull", f"{REPO}@v1"),
                "publish_405": _cli("publish", folders["v1"], "--repo", "org/new")},
    }  # fmt: skip


def scenario_offline(ctx: dict) -> dict:
    from priorzoo import hub, sources

    shas, folders = ctx["shas"], ctx["folders"]
    v1_path, v1_sha = sources.pull(REPO, "v1")
    _, sha_sha = sources.pull(REPO, shas["v1"])
    source = f"hf:{REPO}@v1"
    equal, _ = _values(f"value={TEST_PRIOR}@{source}", folders["v1"])
    return {
        "pull_v1": v1_sha, "pull_sha": sha_sha, "weights_equal": _weights_equal(v1_path, folders["v1"]),
        "registry": {"resolved": sources.RESOLVED_SOURCES[source], "values_equal": equal},
        "errors": {"not_cached": _error(lambda: sources.pull(REPO, "v9")),
                   "publish": _error(lambda: hub.publish(folders["v1"], REPO))},
        "cli_code": _cli("pull", f"{REPO}@v9")["code"],
    }  # fmt: skip


def scenario_nonet(ctx: dict) -> dict:
    from priorzoo import hub, sources

    return {
        "cached_v1": sources.pull(REPO, "v1")[1],
        "errors": {"pull": _error(lambda: sources.pull("org/missing", "v1")),
                   "publish": _error(lambda: hub.publish(ctx["folders"]["v1"], "org/new"))},
    }  # fmt: skip


def scenario_realhub(ctx: dict) -> dict:
    from huggingface_hub import HfApi

    from priorzoo import hub, sources

    api = HfApi()
    repo = f"{api.whoami()['name']}/priorzoo-test-{uuid.uuid4().hex[:8]}"
    try:
        result = hub.publish(ctx["folder"], repo, tag="v1", private=True)
        path, sha = sources.pull(repo, "v1")
        return {"commit": result.commit, "pulled": sha, "weights_equal": _weights_equal(path, ctx["folder"]),
                "digests": file_digests(path)}  # fmt: skip
    finally:
        api.delete_repo(repo, missing_ok=True)


if __name__ == "__mp_main__":  # a bench worker spawned by a scenario: it loads the test prior too
    register_test_prior()

if __name__ == "__main__":
    torch.set_num_threads(1)
    register_test_prior()
    scenario, context = sys.argv[1], json.loads(sys.argv[2])
    result = globals()[f"scenario_{scenario}"](context)
    print("RESULT " + json.dumps(result))
