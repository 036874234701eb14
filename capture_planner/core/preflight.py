"""Whole-scenario check before anything starts: schema, URDF, inertias, target, initial state.

``core.config`` validates each key on its own; this module checks what needs the keys together
and the robot description: the URDF loads (masses positive, inertias positive definite), the base
overrides are physical, the target's inertia satisfies the triangle inequality and its quaternion
is a unit quaternion, and the initial joint/base vectors match the robot.  Every problem is one
``ConfigError`` line naming the key or the file, so ``capture-plan`` and ``capture-suite`` can fail
with exit 2 before a node or a solver is started.  Cheap: no CasADi function is built.
"""

from __future__ import annotations

from .config import ConfigError, Scenario


def check_scenario(scenario: Scenario) -> None:
    """Raise ``ConfigError`` (one line, naming the key or file) if the scenario cannot be run."""
    from .model import URDFError, model_from_scenario
    from .target import TargetProperties, TargetState

    try:
        model = model_from_scenario(scenario)
    except ConfigError:
        raise
    except URDFError as exc:
        raise ConfigError(f"config key 'scenario.urdf': {_one_line(exc)}") from None
    except ValueError as exc:  # base.inertia/base.mass overrides (not positive definite...)
        raise ConfigError(f"config keys 'base.*': {_one_line(exc)}") from None
    n = model.n_joints
    checks = (("initial.joint_positions", (n,)), ("initial.joint_velocities", (0, n)),
              ("sim.kp", (n,)), ("sim.kd", (n,)),
              ("initial.base_pose", (0, 3) if model.planar else (0, 7)))
    for key, allowed in checks:
        got = len(scenario[key])
        if got not in allowed:
            raise ConfigError(f"config key '{key}': expected {' or '.join(map(str, allowed))} "
                              f"entries for this robot ({n} joints), got {got}")
    try:
        TargetProperties.from_scenario(scenario)
        TargetState.from_scenario(scenario)
    except ValueError as exc:
        text = _one_line(exc)
        raise ConfigError(text if text.startswith("target.") else f"config keys 'target.*': {text}"
                          ) from None


def _one_line(exc: BaseException, limit: int = 300) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[:limit] + "..."


__all__ = ["check_scenario"]
