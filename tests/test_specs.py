"""The prior spec grammar and the registry's validation: round trips and one-line errors."""

from __future__ import annotations

import pytest

from priorzoo.errors import UsageError
from priorzoo.priors import DEFAULT_SPECS, PriorSpec, list_priors, parse_spec, resolve_specs
from priorzoo.priors.registry import build_prior, needs_of, validate


@pytest.mark.parametrize("text", [
    "policy=discretized-50",
    "policy=discretized-20:expert",
    "success=noisy-1.7-9.9",
    "value=none",
    "policy=expert",
    "policy=gaussian-30:discretized-20:expert",
    "success=env",
])
def test_round_trip(text):
    assert str(parse_spec(text)) == text


def test_round_trip_with_source(tmp_path):
    text = f"value=oracle-5@{tmp_path}"
    spec = parse_spec(text)
    assert str(spec) == text
    assert spec.source == str(tmp_path) and spec.params == (5.0,) and spec.name == "oracle"


def test_parse_structure():
    spec = parse_spec("policy=discretized-20:expert")
    assert spec == PriorSpec("policy", "discretized", (20.0,), None, PriorSpec("policy", "expert"))
    spec = parse_spec("success=noisy-1.7-9.9")
    assert (spec.kind, spec.name, spec.params) == ("success", "noisy", (1.7, 9.9))
    # the source after ':' belongs to the inner (base) prior
    spec = parse_spec("policy=discretized-20:distilled@model_cards/distilled")
    assert spec.source is None and spec.base.source == "model_cards/distilled"
    # a hub source may carry its own '@REVISION'
    spec = parse_spec("value=oracle@hf:org/name@v1")
    assert spec.source == "hf:org/name@v1"
    assert str(spec) == "value=oracle@hf:org/name@v1"


def usage_error(fn, *args) -> str:
    with pytest.raises(UsageError) as info:
        fn(*args)
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert msg.strip(), "empty message"
    return msg


def check(text: str) -> str:
    """Parse and fully validate a spec (what a command does before it builds or lists anything)."""
    return usage_error(lambda: validate(parse_spec(text)))


def test_unknown_kind_suggests():
    msg = check("polcy=expert")
    assert "polcy" in msg and "did you mean 'policy'" in msg


def test_missing_equals():
    msg = check("discretized-50")
    assert "discretized-50" in msg and "KIND=" in msg


def test_unknown_name_close_match():
    msg = check("policy=discretised-50")
    assert "discretised" in msg and "did you mean 'discretized'" in msg
    msg = check("success=nosy")
    assert "nosy" in msg and "did you mean 'noisy'" in msg


def test_out_of_range():
    msg = check("policy=discretized-150")
    assert "150" in msg and "out of range" in msg and "0 to 100" in msg


def test_not_a_number():
    msg = check("policy=discretized-x")
    assert "'x'" in msg and "not a number" in msg
    msg = check("success=noisy-1.7-abc")
    assert "abc" in msg and "not a number" in msg


def test_too_many_numbers():
    msg = check("policy=discretized-50-3")
    assert "too many numbers" in msg and "discretized-NOISE" in msg
    msg = check("policy=expert-3")
    assert "too many numbers" in msg and "no numbers" in msg


def test_missing_checkpoint_source():
    msg = check("value=oracle-5")
    assert "checkpoint" in msg and "oracle" in msg and "@PATH" in msg


def test_checkpoint_path_missing(tmp_path, task):
    missing = tmp_path / "nope"
    validate(parse_spec(f"value=oracle-5@{missing}"))  # pure: nothing is read before the prior is built
    msg = usage_error(build_prior, f"value=oracle-5@{missing}", task, 0)
    assert str(missing) in msg and "not found" in msg


def test_source_on_prior_without_checkpoint():
    msg = check("policy=expert@somewhere")
    assert "somewhere" in msg and "no checkpoint" in msg


def test_empty_source():
    msg = check("value=oracle@")
    assert "empty source" in msg


def test_none_with_numbers():
    msg = check("value=none-3")
    assert "none" in msg and "no numbers" in msg


def test_base_on_non_wrapping_prior():
    msg = check("policy=expert:expert")
    assert "expert" in msg and "base" in msg
    msg = check("success=noisy:env")
    assert "noisy" in msg and "base" in msg


def test_bad_base_is_reported():
    msg = check("policy=discretized-20:expret")
    assert "expret" in msg and "did you mean 'expert'" in msg


def test_build_validates_too(task):
    usage_error(build_prior, "policy=discretized-150", task, 0)
    assert build_prior("value=none", task, 0) is None


def test_resolve_specs_defaults():
    specs = resolve_specs()
    assert {k: str(s) for k, s in specs.items()} == {k: f"{k}={v}" for k, v in DEFAULT_SPECS.items()}
    assert str(specs["policy"]) == "policy=distilled"
    assert str(specs["value"]) == "value=progress"
    assert str(specs["success"]) == "success=env"


def test_resolve_specs_overrides():
    specs = resolve_specs(["policy=discretized-50", "value=none"])
    assert str(specs["policy"]) == "policy=discretized-50"
    assert str(specs["success"]) == "success=env"
    specs = resolve_specs(["success=noisy-1.7-9.9"], defaults={"policy": "none", "value": "none", "success": "none"})
    assert [str(s) for s in specs.values()] == ["policy=none", "value=none", "success=noisy-1.7-9.9"]


def test_resolve_specs_kind_twice():
    msg = usage_error(resolve_specs, ["policy=expert", "policy=discretized-20"])
    assert "policy" in msg and "twice" in msg and "discretized-20" in msg


def test_resolve_specs_validates():
    msg = usage_error(resolve_specs, ["policy=discretized-150"])
    assert "150" in msg


def test_registry_contents_and_needs():
    names = {(p.kind, p.name) for p in list_priors()}
    assert {("policy", "expert"), ("policy", "discretized"), ("policy", "gaussian"),
            ("success", "env"), ("success", "noisy"), ("value", "oracle")} <= names
    assert all(p.kind == "policy" for p in list_priors("policy"))
    # a wrapper reads what its base reads
    assert needs_of(parse_spec("policy=discretized-50")) == {"state"}
    assert needs_of(parse_spec("success=noisy")) == {"success"}
    assert needs_of(parse_spec("value=none")) == frozenset()


def test_numbers_survive_the_round_trip():
    spec = parse_spec("success=noisy-1.234567-9.9")
    assert parse_spec(str(spec)) == spec
