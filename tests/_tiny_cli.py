"""`python tests/_tiny_cli.py train ...`: the real `priorzoo.cli` entry point, with the tiny
hyperparameters that the CLI does not expose (seed frames, batch, hidden size) patched into
`make_config`, so that subprocess tests of kill/resume/Ctrl-C run in seconds on a CPU.
`PRIORZOO_TINY_EXTRA` (JSON) adds more overrides, e.g. '{"image_size": 36}'. FAC's priors default
to conftest's state-only ones."""

from __future__ import annotations

import json
import os

from conftest import with_state_priors

import priorzoo.config as config

TINY = dict(num_seed_frames=500, batch_size=32, hidden_dim=32, replay_capacity=100_000)
TINY.update(json.loads(os.environ.get("PRIORZOO_TINY_EXTRA", "{}")))
_make_config = config.make_config


def make_config(*args, **kwargs):
    kwargs["priors"] = with_state_priors(kwargs.get("priors", ()), kwargs.get("method", "fac"))
    return _make_config(*args, **{**TINY, **kwargs})


config.make_config = make_config  # cli.train imports it from the module at call time

if __name__ == "__main__":
    from priorzoo.cli import main

    main()
