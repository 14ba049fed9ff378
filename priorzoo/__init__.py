"""priorzoo: Foundation Reinforcement Learning (a zoo of policy, value and success priors, and the
Foundation Actor-Critic on Meta-World). See README.md; the command line is `priorzoo --help`."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("priorzoo")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0.0.0+unknown"
