"""Minimum-time bound: the fastest flying lap of the plant model (SPEC section 8).

Needs the optional extra ``pip install -e ".[bound]"`` (CasADi, whose wheels ship IPOPT);
CasADi is imported only when a problem is actually solved, so a cached result and the rest
of jaxdrift work without it.
"""

from jaxdrift.bound.lap import min_time_lap
from jaxdrift.bound.model import INSTALL_HINT, import_casadi
from jaxdrift.bound.ocp import BoundOptions, arc_length_mesh, solve_ocp
from jaxdrift.bound.replay import replay_solution
from jaxdrift.bound.report import summary_rows, write_results

__all__ = [
    "INSTALL_HINT", "BoundOptions", "arc_length_mesh", "import_casadi", "min_time_lap",
    "replay_solution", "solve_ocp", "summary_rows", "write_results",
]  # fmt: skip
