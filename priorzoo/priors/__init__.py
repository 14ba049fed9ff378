"""The prior zoo. `build_prior("policy=discretized-50", task, seed)`; `list_priors()`."""

from priorzoo.priors import learned, policy, success, value, vip  # noqa: F401  (register the families)
from priorzoo.priors.base import KINDS, PolicyPrior, Prior, SuccessPrior, ValuePrior
from priorzoo.priors.registry import build_prior, list_priors, needs_of, register_prior
from priorzoo.priors.set import DEFAULT_SPECS, PriorSet, resolve_specs
from priorzoo.priors.spec import PriorSpec, parse_spec

__all__ = [
    "KINDS", "DEFAULT_SPECS", "PolicyPrior", "Prior", "PriorSet", "PriorSpec", "SuccessPrior",
    "ValuePrior", "build_prior", "list_priors", "needs_of", "parse_spec", "register_prior",
    "resolve_specs",
]
