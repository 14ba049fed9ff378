"""Benchmark suites: small declarative TOML files, shipped in priorzoo/suites/ (or any path).

    name = "fig3"
    description = "..."
    [scales.paper]                  # the paper's setting: pixels, its frames, 8 tasks, 3 seeds
    obs = "pixels"; frames = 1000000; seeds = 3; tasks = [...]
    [scales.cpu]                    # a state agent that finishes on a 2-core machine
    obs = "state"; frames = 100000; seeds = 2; tasks = [...]
    [defaults]                      # priors every variant starts from (kinds not named: DEFAULT_SPECS)
    priors = ["value=goal-distance"]
    [[variants]]
    name = "no policy"; method = "fac"; priors = ["policy=none"]   # also alpha, beta
    [[variants]]                    # a variant may run on some tasks only, or longer
    name = "DrQ-v2 3x frames"; method = "drqv2"; tasks = ["door-open"]; frames_factor = 3
    [[lines]]                       # more priors evaluated alone, drawn as horizontal lines
    spec = "policy=expert"          # (every policy prior a run uses gets its line anyway)
    [sweep]                         # variants that differ in one number: drawn against it
    label = "noise (%)"; values = { "discretized" = 0, "discretized-50" = 50 }
    [[figures]]                     # some variants again in a curves figure of their own
    name = "learned value"; variants = ["FAC (learned value)", "no policy (learned value)"]

A scale may also set eval_every, eval_episodes and any other TrainConfig field under `train`.
Priors of FAC variants resolve in this order, later wins: the method's defaults, the suite's
[defaults], the user's `--prior` overrides, then the variant's own priors (an ablation's
`policy=none` stays). Baseline variants (drqv2, drqv2-success) use only their own priors.
`{task}` in any spec is replaced by the run's task (e.g. `value=oracle@reports/oracles/{task}`).
A suite's specs are parsed when it is loaded, the user's by `expand`; the runs carry the parsed
specs (priorzoo.priors.spec).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from priorzoo.checks import check_range
from priorzoo.config import TrainConfig, make_config
from priorzoo.errors import UsageError, unknown
from priorzoo.methods import get_method
from priorzoo.paths import SUITES_DIR
from priorzoo.priors.spec import PriorSpec, parse_spec
from priorzoo.tasks import get_task

SCALES = ("paper", "cpu")
DEFAULT_SUITE = "fac"  # what `priorzoo bench` runs with no suite named


@dataclass(frozen=True)
class Variant:
    name: str
    method: str = "fac"
    priors: tuple[PriorSpec, ...] = ()
    alpha: float | None = None
    beta: float | None = None
    preset: str | None = None  # the method's preset (priorzoo.methods); default: the obs mode's
    train: dict = field(default_factory=dict)  # settings of this variant, over the scale's
    seeds: int | None = None  # at most this many seeds for this variant (e.g. a costly reference)
    tasks: tuple[str, ...] | None = None  # only these of the scale's tasks (default: all)
    frames_factor: float = 1.0  # this many times the scale's frames (a baseline given 3x the budget)


@dataclass(frozen=True)
class Scale:
    obs: str
    frames: int
    seeds: int
    tasks: tuple[str, ...]
    eval_every: int = 10_000
    eval_episodes: int = 20
    train: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Sweep:
    """Variants that differ in one number, drawn against it in the report (priorzoo.report.sweep)."""

    label: str  # the x axis, e.g. "uniform noise in the discretized policy (%)"
    values: dict[str, float]  # variant name -> its value


@dataclass(frozen=True)
class Tuning:
    """A tuning suite's choice (priorzoo.bench.tuning): which preset is chosen among which variants."""

    rule: str  # a name in TUNING_RULES (below), fixed before the runs
    choose: dict[str, tuple[str, ...]]  # "method.preset" -> the variants it is chosen among


@dataclass(frozen=True)
class Suite:
    name: str
    description: str
    scales: dict[str, Scale]
    variants: tuple[Variant, ...]
    defaults: tuple[PriorSpec, ...] = ()
    lines: tuple[str, ...] = ()
    sweep: Sweep | None = None
    tuning: Tuning | None = None
    figures: dict[str, tuple[str, ...]] = field(default_factory=dict)  # figure name -> its variants


@dataclass(frozen=True)
class RunSpec:
    """One run of a suite: everything needed to train it and to find its directory again."""

    suite: str
    task: str
    variant: str
    seed: int
    config: TrainConfig

    @property
    def run_id(self) -> str:
        """Stable id of the configuration, ignoring fields a resume may change (frames, device, ...)."""
        d = self.config.identity()
        return "r" + hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:9]  # never all digits

    def directory(self, root: Path) -> Path:
        return run_directory(root, self.suite, self.task, self.variant, self.seed, self.run_id)

    @property
    def label(self) -> str:
        return f"{self.suite}/{self.task}/{self.variant}/seed{self.seed}"


def variant_slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def run_directory(root: Path, suite: str, task: str, variant: str, seed: int, run_id: str) -> Path:
    """Where a bench under `root` keeps one run (the results table names its rows the same way)."""
    return Path(root) / "runs" / suite / task / variant_slug(variant) / f"seed{seed}-{run_id}"


def _train_settings() -> tuple[str, ...]:
    """What a scale's `train` table may set: TrainConfig fields and those of every agent's config
    (make_config refuses one the variant's agent lacks), less those the suite or the command line
    sets itself (task, obs, method, frames, seed, priors, eval cadence)."""
    from priorzoo.agent import AGENTS

    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    fields |= {f.name for entry in AGENTS.values() for f in dataclasses.fields(entry.config)}
    fields -= {"task", "obs", "method", "frames", "seed", "priors", "reward", "agent", "beta",
               "eval_every_frames", "checkpoint_every_frames", "eval_episodes"}  # fmt: skip
    return tuple(sorted(fields | {"reward_scale"}))


TRAIN_SETTINGS = _train_settings()


def available_suites() -> list[str]:
    return sorted(p.stem for p in SUITES_DIR.glob("*.toml"))


def load_suite(name_or_path: str) -> Suite:
    path = Path(name_or_path)
    if not path.suffix:
        path = SUITES_DIR / f"{name_or_path}.toml"
    if not path.is_file():
        raise unknown("suite", name_or_path, available_suites())
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"suite file '{path}' is not valid TOML: {e}") from None
    try:
        scales = {k: Scale(**{**v, "tasks": tuple(v["tasks"])}) for k, v in raw["scales"].items()}
        variants = tuple(Variant(**{**v, "priors": tuple(map(parse_spec, v.get("priors", ()))),
                                    **({"tasks": tuple(v["tasks"])} if "tasks" in v else {})})
                         for v in raw["variants"])  # fmt: skip
        sweep = Sweep(raw["sweep"]["label"], dict(raw["sweep"]["values"])) if "sweep" in raw else None
        tuning = (Tuning(raw["tuning"]["rule"], {k: tuple(v) for k, v in raw["tuning"]["choose"].items()})
                  if "tuning" in raw else None)  # fmt: skip
        figures = {f["name"]: tuple(f["variants"]) for f in raw.get("figures", ())}
        suite = Suite(raw.get("name", path.stem), raw.get("description", ""), scales, variants,
                      tuple(map(parse_spec, raw.get("defaults", {}).get("priors", ()))),
                      tuple(line["spec"] for line in raw.get("lines", ())), sweep, tuning, figures)  # fmt: skip
    except (KeyError, TypeError) as e:
        raise UsageError(f"suite file '{path}' is malformed: {e}") from None
    for scale_name, scale in suite.scales.items():
        if scale_name not in SCALES:
            raise unknown("scale", scale_name, SCALES, where=f"in suite '{suite.name}'")
        for key in scale.train:  # a typo here would otherwise surface as a TypeError traceback
            if key not in TRAIN_SETTINGS:
                raise unknown("train setting", key, TRAIN_SETTINGS,
                              where=f"in suite '{suite.name}' (scales.{scale_name}.train)")  # fmt: skip
    for v in suite.variants:
        for task in v.tasks or ():
            get_task(task)  # an unknown name fails here with the known ones listed
        if isinstance(v.frames_factor, bool) or not isinstance(v.frames_factor, (int, float)) or v.frames_factor <= 0:
            raise UsageError(f"suite '{suite.name}', variant '{v.name}': frames_factor must be > 0, got {v.frames_factor}")
        for key in v.train:
            if key not in TRAIN_SETTINGS:
                raise unknown("train setting", key, TRAIN_SETTINGS, where=f"in suite '{suite.name}' (variant '{v.name}')")
    for name, value in (suite.sweep.values if suite.sweep else {}).items():
        check_variant(suite, name, f"in suite '{suite.name}' ([sweep] values)")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"suite '{suite.name}', [sweep] value of '{name}' must be a number, got {value!r}")
    check_distinct(suite, suite.figures, "[[figures]]", "their files would collide")
    for figure, names in suite.figures.items():
        for name in names:
            check_variant(suite, name, f"in suite '{suite.name}' ([[figures]] '{figure}')")
    for v in suite.variants:
        if "," in v.name:  # `--variants a,b` could never name it
            raise UsageError(f"suite '{suite.name}': variant name '{v.name}' has a comma (--variants splits on them)")
    check_distinct(suite, [v.name for v in suite.variants], "variants", "their run directories would collide")
    if suite.tuning is not None:
        check_tuning(suite)
    return suite


def check_variant(suite: Suite, name: str, where: str) -> None:
    """`name`, used by another table of the suite, must be one of its variants."""
    names = [v.name for v in suite.variants]
    if name not in names:
        raise unknown("variant", name, names, where=where)


def check_distinct(suite: Suite, names: Iterable[str], what: str, clash: str) -> None:
    """Names with one slug would share a file or directory: one line naming both."""
    seen: dict[str, str] = {}  # slug -> name
    for name in names:
        if variant_slug(name) in seen:
            raise UsageError(f"suite '{suite.name}' has two {what} named alike: '{seen[variant_slug(name)]}' "
                             f"and '{name}' ({clash})")  # fmt: skip
        seen[variant_slug(name)] = name


# how a tuning suite picks a winner, by name (priorzoo.bench.tuning computes it)
TUNING_RULES = {
    "auc": "the highest mean area under the success curve (the mean success rate over the evaluations "
           "after frame 0), averaged over the tuning tasks and seeds; a tie goes to the variant listed first",
}  # fmt: skip


def check_tuning(suite: Suite) -> None:
    """A tuning suite keeps the protocol: no evaluation task, the same budget for every method, and
    variants that say their whole configuration (a preset chosen from them cannot move them)."""
    t = suite.tuning
    where = f"tuning suite '{suite.name}'"
    if t.rule not in TUNING_RULES:
        raise unknown("tuning rule", t.rule, TUNING_RULES, where=f"in {where}")
    for scale_name, scale in suite.scales.items():
        for task in scale.tasks:
            if get_task(task).paper:
                raise UsageError(f"{where} (scales.{scale_name}) names the evaluation task '{task}'; "
                                 "tuning tasks must lie outside the paper's eight (priorzoo tasks)")  # fmt: skip
    by_method: dict[str, list[str]] = {}
    for v in suite.variants:
        if v.preset is None:
            raise UsageError(f"{where}, variant '{v.name}': name the preset it starts from (e.g. preset = \"paper\"), "
                             "so that choosing a default preset never changes a tuning run")  # fmt: skip
        if v.seeds is not None or v.tasks is not None or v.frames_factor != 1:
            raise UsageError(f"{where}, variant '{v.name}': seeds, tasks and frames_factor must be the scale's "
                             "(every configuration gets the same budget)")  # fmt: skip
        by_method.setdefault(v.method, []).append(v.name)
    sizes = {m: len(names) for m, names in by_method.items()}
    if len(set(sizes.values())) > 1:
        raise UsageError(f"{where}: unequal budgets, configurations per method: "
                         + ", ".join(f"{m} {n}" for m, n in sizes.items()))  # fmt: skip
    for key, names in t.choose.items():
        method, dot, preset = key.partition(".")
        if not dot or not preset:
            raise UsageError(f"{where}: [tuning.choose] key '{key}' must be METHOD.PRESET, e.g. fac.cpu")
        get_method(method)
        for name in names:
            check_variant(suite, name, f"in {where} ('{key}')")
            if name not in by_method.get(method, ()):
                raise UsageError(f"{where}: '{key}' is chosen among the variants of method '{method}', "
                                 f"but '{name}' runs another method")  # fmt: skip


def expand(suite: Suite, scale: str, overrides: tuple[str, ...] = (), tasks: tuple[str, ...] | None = None,
           seeds: int | None = None, frames: int | None = None, obs: str | None = None,
           variants: tuple[str, ...] | None = None, video_every: int | None = None) -> list[RunSpec]:  # fmt: skip
    """Every run of a suite at a scale (of the named `variants` only), with the user's overrides."""
    if scale not in suite.scales:
        raise unknown("scale", scale, suite.scales, where=f"of suite '{suite.name}'")
    names = [v.name for v in suite.variants]
    for name in variants or ():
        if name not in names:
            raise unknown("variant", name, names, where=f"of suite '{suite.name}'")
    chosen_variants = [v for v in suite.variants if variants is None or v.name in variants]
    sc = suite.scales[scale]
    if seeds is not None:
        check_range("--seeds", seeds, 1)
    user: dict[str, PriorSpec] = {}
    for text in overrides:  # as `priorzoo train` does: one spec per kind
        spec = parse_spec(text)
        if spec.kind in user:
            raise UsageError(f"prior kind '{spec.kind}' given twice ('{user[spec.kind]}', '{text}')")
        user[spec.kind] = spec
    base = {s.kind: s for s in suite.defaults}
    runs = []
    # a task named twice (--tasks a,a) would be two runs in one directory
    task_names = list(dict.fromkeys(get_task(t).name for t in (tasks or sc.tasks)))
    # seed 1 of every task and variant first: a bench stopped part-way has covered them all once
    for seed in range(1, (seeds if seeds is not None else sc.seeds) + 1):
        for task in task_names:
            for variant in chosen_variants:
                if variant.seeds is not None and seed > variant.seeds:
                    continue
                if variant.tasks is not None and task not in {get_task(t).name for t in variant.tasks}:
                    continue
                own = {s.kind: s for s in variant.priors}
                # Baselines keep their own priors: a `--prior` override must not turn DrQ-v2 into FAC.
                chosen = {**base, **user, **own} if get_method(variant.method).takes_priors else own
                priors = tuple(s.for_task(task) for s in chosen.values())  # wherever the spec came from
                settings = {**sc.train, **variant.train}
                if video_every is not None:  # resumable: the run keeps its directory (run_id)
                    settings["video_every"] = video_every
                cfg = make_config(task, obs=obs or sc.obs, method=variant.method, priors=priors,
                                  alpha=variant.alpha, beta=variant.beta, preset=variant.preset, seed=seed,
                                  frames=round((frames if frames is not None else sc.frames) * variant.frames_factor),
                                  eval_every_frames=sc.eval_every, checkpoint_every_frames=sc.eval_every,
                                  eval_episodes=sc.eval_episodes, **settings)  # fmt: skip
                runs.append(RunSpec(suite.name, task, variant.name, seed, cfg))
    if not runs:  # each chosen variant runs on other tasks: say so before --out is made, not "0 runs"
        only = "; ".join(f"'{v.name}' runs only on {', '.join(v.tasks or ())}" for v in chosen_variants)
        raise UsageError(f"suite '{suite.name}': no run on {', '.join(task_names)}: {only}")
    return runs
