"""Errors of the policy layer: one line naming the problem (the CLI prints it)."""

from twin.errors import TwinError


class PolicyError(TwinError):
    """Missing weights, a bad checkpoint, or input the policy cannot take."""


class PolicyConfigError(PolicyError, ValueError):
    """A policy configuration that cannot be built (an unknown variant, sizes that do not fit)."""
