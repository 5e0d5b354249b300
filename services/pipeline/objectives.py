"""Which objective a command plans for, and the predictor's parameters: chosen once, here.

``--objective optwind`` is the source's formulation (eqs. 8-12); ``--objective model`` the
predictor of reconstruction (``planner.recon``) with the parameters of ``--recon-params``
(default: the repository's ``scenarios/params/reconstructability.toml``, which ``skylight
calibrate`` writes). A pit scenario without ``--objective`` plans for
:data:`DEFAULT_OBJECTIVE` (the measurements behind the choice: ``docs/results/objective.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from scenarios import builtin
from services.pipeline.errors import UserError

#: The repository's predictor parameters (``skylight calibrate`` writes them).
DEFAULT_RECON_PARAMS = builtin("params", "reconstructability.toml")

#: What a pit scenario plans for when no ``--objective`` is given.
DEFAULT_OBJECTIVE = "model"

OBJECTIVES = ("optwind", "model")


def recon_params(path: Path | None = None) -> Any:
    """The predictor's parameters (``planner.recon.params.ReconParams``) from ``path``
    (default :data:`DEFAULT_RECON_PARAMS`); a bad file is a UserError naming file and key."""
    from planner.recon.params import ReconParams

    try:
        return ReconParams.from_file(path or DEFAULT_RECON_PARAMS)
    except ValueError as exc:
        raise UserError(f"--recon-params {exc}") from None


def objective_name_for(name: str | None, instance: Any, *, team: bool = False) -> str:
    """The objective a scheduler or mission of ``instance`` flies: ``name``, or when None the
    default (:data:`DEFAULT_OBJECTIVE`) for one rover on an instance with view geometry and
    OPTWIND for a team or an instance without it (the model objective scores neither).
    A UserError when ``name`` is the model objective and the instance cannot take it."""
    if name is None:
        return DEFAULT_OBJECTIVE if instance.has_view_geometry and not team else "optwind"
    if name == "model" and not instance.has_view_geometry:
        raise UserError(f"--objective model: the instance {instance.name!r} has no view "
                        "geometry (a camera and footprints, from a scenario's prepare); the "
                        "model objective cannot score it. Use --objective optwind")
    if name == "model" and team:
        raise UserError("--objective model: a team's schedulers maximise the OPTWIND "
                        "objective only")
    return name


def objective(name: str | None, params_path: Path | None = None) -> Any:
    """The ``planner.objective`` object of ``--objective NAME`` (None: the default)."""
    from planner.objective import objective_of

    name = name or DEFAULT_OBJECTIVE
    if name not in OBJECTIVES:
        raise UserError(f"--objective: unknown {name!r}; expected one of {', '.join(OBJECTIVES)}")
    return objective_of(name, recon_params(params_path) if name == "model" else None)


def objectives(names: str, params_path: Path | None = None) -> list[Any]:
    """A comma-separated ``--objective`` list, in order, each once."""
    got = [n.strip() for n in names.split(",") if n.strip()]
    if not got:
        raise UserError(f"--objective: no objective in {names!r}; expected "
                        f"{' or '.join(OBJECTIVES)} (or both, comma-separated)")
    return [objective(n, params_path) for n in dict.fromkeys(got)]


def add_arguments(parser: Any, *, several: bool = False) -> None:
    """The ``--objective`` and ``--recon-params`` flags."""
    if several:
        parser.add_argument("--objective", default=DEFAULT_OBJECTIVE, metavar="NAMES",
                            help="comma-separated objectives to plan for: optwind (eqs. 8-12), "
                                 "model (the predictor of reconstruction), or both "
                                 f"(default {DEFAULT_OBJECTIVE})")
    else:
        parser.add_argument("--objective", default=None, choices=OBJECTIVES,
                            help="what the solver maximises: optwind (the source's eqs. 8-12) "
                                 "or model (the predicted reconstruction, planner.recon); "
                                 f"default {DEFAULT_OBJECTIVE} (a team's, and an instance's "
                                 "without view geometry: optwind)")
    parser.add_argument("--recon-params", type=Path, default=None, metavar="FILE.toml",
                        help="the predictor's parameters (default "
                             "scenarios/params/reconstructability.toml, written by "
                             "skylight calibrate)")
