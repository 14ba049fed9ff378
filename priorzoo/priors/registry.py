"""The prior zoo's registry: `@register_prior` on a factory, `build_prior(spec, task, seed)`.

A provider family lives in one small module; importing `priorzoo.priors` (which any import of
this module does first) imports them all. A family that reads what the layers above the zoo make
(`value=oracle` rebuilds a trained agent: priorzoo.trained) is loaded by name at the first
registry lookup (BUILTIN_PLUGINS), like a plugin, so that the zoo never imports upward. Other
installed distributions add providers through the entry-point group `priorzoo.priors`: each
entry point names a module whose import registers its providers. Plugins load at the first
registry lookup; one that fails to import is reported in one line and skipped.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch

from priorzoo.agent.device import AUTO, resolve_device
from priorzoo.errors import UsageError, unknown
from priorzoo.paths import SHIPPED_DIR
from priorzoo.priors.base import KINDS, Prior
from priorzoo.priors.spec import PriorSpec, parse_spec
from priorzoo.sources import is_hub_source, parse_hub_source, resolve_hub_source
from priorzoo.tasks import Task

# Checkpoints trained by this repository's own pipelines (priorzoo distill), next to the package;
# PRIORZOO_CHECKPOINTS points elsewhere (e.g. for an install without the repository).
CHECKPOINTS_ENV = "PRIORZOO_CHECKPOINTS"


def shipped_dir() -> Path:
    return Path(os.environ.get(CHECKPOINTS_ENV, SHIPPED_DIR)).expanduser()


@dataclass(frozen=True)
class Param:
    name: str
    low: float
    high: float
    default: float
    unit: str = ""


@dataclass(frozen=True)
class Provider:
    kind: str
    name: str
    factory: Callable[..., Prior]
    description: str
    needs: frozenset[str] = frozenset()  # observation keys (see priors.base)
    params: tuple[Param, ...] = ()
    checkpoint: bool = False  # needs a source: `NAME@PATH`
    shipped: str | None = None  # the source when none is given: this folder of shipped_dir()
    wraps: bool = False  # transforms a base policy: `NAME:PRIOR`, default base `expert`
    extra: tuple[str, ...] = field(default=())  # other things it needs, for `priors list`
    # reads a source's header only and describes it in one line (UsageError: not a checkpoint
    # of this provider); default: a priorzoo checkpoint folder (config.json + model.safetensors)
    header: Callable[[Path], str] | None = None
    distribution: str = "priorzoo"  # the installed distribution that registered it

    def requirements(self) -> str:
        parts = sorted(self.needs) + list(self.extra) + (["base's"] if self.wraps else [])
        if self.checkpoint:
            parts.append("checkpoint (shipped)" if self.shipped else "checkpoint")
        return ", ".join(parts) or "-"

    def signature(self) -> str:
        return self.name + "".join(f"-{p.name.upper()}" for p in self.params)

    def peek(self, source: Path) -> str:
        """What the checkpoint at `source` holds, from its header (cheap: no weights are read)."""
        if self.header is not None:
            return self.header(source)
        from priorzoo.checkpoint import peek_folder  # priorzoo.checkpoint imports priorzoo.priors

        return peek_folder(source, self.kind, self.name)


_REGISTRY: dict[tuple[str, str], Provider] = {}
PLUGIN_GROUP = "priorzoo.priors"
BUILTIN_PLUGINS = ("priorzoo.trained",)  # priorzoo's own families above the zoo (see the docstring)
_loading: list[str] = []  # the distribution whose plugin module is being imported, if any
_plugins_loaded = False


def register_prior(kind: str, name: str, description: str, **options) -> Callable:
    """Decorator: register `factory(task, seed, *params, source=..., base=...) -> Prior`."""
    if kind not in KINDS:
        raise ValueError(f"register_prior: unknown kind '{kind}'; accepted: {', '.join(KINDS)}")

    def decorate(factory: Callable[..., Prior]) -> Callable[..., Prior]:
        key = (kind, name)
        module = factory.__module__
        dist = _loading[-1] if _loading else "priorzoo" if module.split(".")[0] == "priorzoo" else module
        if key in _REGISTRY:
            raise UsageError(f"prior {kind}={name} is registered twice: by '{_REGISTRY[key].distribution}' "
                             f"and by '{dist}'")  # fmt: skip
        needs = options.pop("needs", getattr(factory, "needs", frozenset()))
        _REGISTRY[key] = Provider(kind, name, factory, description, frozenset(needs), distribution=dist, **options)
        return factory

    return decorate


def list_priors(kind: str | None = None) -> list[Provider]:
    _load_families()
    return [p for (k, _), p in sorted(_REGISTRY.items()) if kind in (None, k)]


def get_provider(spec: PriorSpec) -> Provider:
    _load_families()
    names = [n for (k, n) in _REGISTRY if k == spec.kind] + ["none"]
    if (spec.kind, spec.name) not in _REGISTRY:
        for known in names:  # `discretized-x`: a known name followed by something not a number
            if spec.name.startswith(known + "-"):
                bad = spec.name[len(known) + 1 :].split("-")[0]
                raise UsageError(f"bad prior spec '{spec}': '{bad}' is not a number")
        raise unknown(f"{spec.kind} prior", spec.name, names)
    return _REGISTRY[(spec.kind, spec.name)]


def resolve_params(spec: PriorSpec, provider: Provider) -> tuple[float, ...]:
    """The spec's numbers, checked against the provider's ranges, defaults filled in."""
    if len(spec.params) > len(provider.params):
        takes = provider.signature() if provider.params else f"{provider.name} (no numbers)"
        raise UsageError(f"bad prior spec '{spec}': too many numbers; accepted: {takes}")
    values = list(spec.params) + [p.default for p in provider.params[len(spec.params) :]]
    for value, param in zip(values, provider.params):
        if not param.low <= value <= param.high:
            raise UsageError(
                f"bad prior spec '{spec}': {param.name} {value:g} out of range; "
                f"accepted: {param.low:g} to {param.high:g}{param.unit}"
            )
    return tuple(values)


def validate(spec: PriorSpec) -> None:
    """Check a spec fully (names, numbers, base, a source where one is needed) without building it.
    Pure: nothing is read or downloaded (a `--dry-run` works offline); `source_of` resolves the
    source where the prior is about to be built, or where a bench pins its Hub commits."""
    if spec.name == "none":
        if spec.params or spec.source or spec.base:
            raise UsageError(f"bad prior spec '{spec}': 'none' takes no numbers, base or source")
        return
    provider = get_provider(spec)
    resolve_params(spec, provider)
    if provider.checkpoint:
        check_source(spec, provider)
    if not provider.checkpoint and spec.source is not None:
        raise UsageError(f"prior '{spec}' takes no checkpoint source (remove '@{spec.source}')")
    if spec.base is not None:
        if not provider.wraps:
            raise UsageError(f"prior '{spec}': {spec.name} does not take a base prior (':')")
        validate(spec.base)


def base_spec(spec: PriorSpec) -> PriorSpec:
    return spec.base or PriorSpec(spec.kind, "expert")


def needs_of(spec: PriorSpec) -> frozenset[str]:
    """Observation keys a spec reads, its base prior's included."""
    if spec.name == "none":
        return frozenset()
    provider = get_provider(spec)
    return provider.needs | (needs_of(base_spec(spec)) if provider.wraps else frozenset())


def build_prior(spec: PriorSpec | str, task: Task, seed: int, device: str | torch.device = AUTO) -> Prior | None:
    """Build the prior a spec names for `task`, its networks on `device` (a run passes its own;
    priorzoo.agent.device); `KIND=none` gives None."""
    spec = parse_spec(spec) if isinstance(spec, str) else spec
    validate(spec)
    if spec.name == "none":
        return None
    provider = get_provider(spec)
    kwargs = {}
    if provider.checkpoint:
        kwargs["source"] = source_of(spec, provider)
    if provider.wraps:
        kwargs["base"] = build_prior(base_spec(spec), task, seed, device)
    return provider.factory(task, seed, *resolve_params(spec, provider), **kwargs).to(resolve_device(device))


def check_source(spec: PriorSpec, provider: Provider) -> None:
    """A checkpoint-backed spec names a source or has a shipped one, a Hub source well formed;
    nothing is read."""
    if spec.source is None and provider.shipped is None:
        raise UsageError(f"prior '{spec}' needs a checkpoint: {spec.kind}={spec.name}@PATH")
    if spec.source is not None and is_hub_source(spec.source):
        parse_hub_source(spec.source)


def source_of(spec: PriorSpec, provider: Provider) -> Path:
    """The checkpoint a spec loads: its `@SOURCE`, else the provider's shipped checkpoint. This
    resolves it: a local path must exist, a Hub source is downloaded (or found in the cache)."""
    check_source(spec, provider)
    if spec.source is not None:
        return resolve_source(spec.source)
    path = shipped_dir() / provider.shipped
    if not path.is_dir():
        raise UsageError(f"prior '{spec}': its shipped checkpoint '{path}' is missing; give one as "
                         f"{spec.kind}={spec.name}@PATH or @hf:ORG/NAME, or set {CHECKPOINTS_ENV}")
    return path


def checkpoint_spec(spec: PriorSpec) -> PriorSpec | None:
    """The spec whose checkpoint `spec` loads: itself, or the base a wrapper transforms; None when
    it loads none."""
    while spec.name != "none":
        provider = get_provider(spec)
        if provider.checkpoint:
            return spec
        if not provider.wraps:
            return None
        spec = base_spec(spec)
    return None


def resolve_checkpoint(spec: PriorSpec) -> Path | None:
    """The checkpoint a spec loads (its own or its base's; a shipped default included), resolved
    (`source_of`); None when it loads none."""
    found = checkpoint_spec(spec)
    return None if found is None else source_of(found, get_provider(found))


def local_checkpoint(spec: PriorSpec) -> Path | None:
    """`resolve_checkpoint`, but None for one from the Hub (pinned by its commit instead)."""
    found = checkpoint_spec(spec)
    if found is None or (found.source or "").startswith("hf:"):
        return None
    return source_of(found, get_provider(found))


def resolve_source(source: str) -> Path:
    """A local checkpoint path (file or folder), checked to exist and be readable; or a Hub source
    `hf:ORG/NAME[@REV]`, downloaded (or found in the Hugging Face cache) by priorzoo.sources,
    which records the commit it resolved to in `priorzoo.sources.RESOLVED_SOURCES[source]`."""
    if is_hub_source(source):
        return resolve_hub_source(source)[0]
    path = Path(source).expanduser()
    if not path.exists():
        raise UsageError(f"checkpoint '{source}' not found")
    return path


def _load_families() -> None:
    global _plugins_loaded
    if not _plugins_loaded:
        _plugins_loaded = True
        for module in BUILTIN_PLUGINS:
            importlib.import_module(module)
        load_plugins()


def load_plugins() -> None:
    """Import every module of the `priorzoo.priors` entry-point group. A plugin that fails to
    import is skipped with one line on stderr; a name another distribution registered is an error."""
    from importlib.metadata import entry_points

    for ep in entry_points(group=PLUGIN_GROUP):
        dist = ep.dist.name if ep.dist is not None else ep.value
        _loading.append(dist)
        try:
            ep.load()
        except UsageError:  # a name clash: which prior a spec means would depend on import order
            raise
        except Exception as e:
            first = str(e).splitlines()[0] if str(e) else ""
            print(f"warning: prior plugin '{ep.name}' of '{dist}' failed to import ({type(e).__name__}: {first}); "
                  "its priors are skipped", file=sys.stderr)  # fmt: skip
        finally:
            _loading.pop()
