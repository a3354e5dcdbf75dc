"""The MPC formulations by name: the one place where "paper" and "eco" become strategy objects.

:class:`~ecocruise.control.PaperFormulation` (the LMPC of eqs. 5-6) lives with the LMPC, and
:class:`~ecocruise.control.EcoFormulation` with the eco MPC, which builds on it; this module sits above both.
"""

from __future__ import annotations

from ._eco import EcoFormulation
from ._mpc import MPCFormulation, PaperFormulation

__all__ = ["FORMULATION_NAMES", "make_formulation"]


#: Names accepted by :func:`make_formulation`.
FORMULATION_NAMES = ("paper", "eco")


def make_formulation(formulation: str | MPCFormulation | None = None) -> MPCFormulation:
    """The formulation named ``formulation`` ("paper" or "eco" with default settings), or the object itself.

    None is the paper's LMPC.
    """
    if formulation is None or formulation == "paper":
        return PaperFormulation()
    if formulation == "eco":
        return EcoFormulation()
    if isinstance(formulation, str):
        raise ValueError(f"unknown MPC formulation {formulation!r}; choose one of {FORMULATION_NAMES}")
    if not isinstance(formulation, MPCFormulation):
        raise ValueError(f"formulation must be a name in {FORMULATION_NAMES} or an MPCFormulation, "
                         f"got {type(formulation).__name__}")
    return formulation
