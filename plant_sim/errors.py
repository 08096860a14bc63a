"""Errors of the plant simulation (kept free of heavy imports: the CLI imports them)."""


class PowerFlowError(RuntimeError):
    """The power flow did not converge."""


class ConvergenceError(RuntimeError):
    """Newton did not converge even with a fresh Jacobian and step halving."""
