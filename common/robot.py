"""Robot models: one MJCF file, loaded by MuJoCo (the emulator) and Pinocchio (the controller).

Both libraries read the same file, so the controller's dynamics are those of the emulated plant
(checked to 1e-9 by ``tests/test_robot.py``). The files live in ``common/models``:

- ``fr3.xml``: the Franka Research 3, written from published figures (see the file's header);
- ``mass1d.xml``: the paper's 1-DoF example, a 10 kg mass on a slide (task space = joint space).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin

from .errors import ModelError

#: FR3 torque-rate limit of libfranka (``include/franka/rate_limiting.h``) in [Nm/s].
FR3_TORQUE_RATE_LIMIT = 1000.0

#: FR3 joint velocity limits in [rad/s] (Franka's FCI table, docs/fr3-model.md).
FR3_VELOCITY_LIMITS = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])

#: The usual FR3 home configuration in [rad].
FR3_HOME = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])

EE_SITE = "ee"


def model_path(name: str) -> Path:
    """Path of a model file shipped with vicmpc.

    Args:
        name: ``"fr3"`` or ``"mass1d"`` (or a path to an MJCF file of your own).
    """
    candidate = Path(name)
    if candidate.suffix == ".xml" and candidate.exists():
        return candidate
    path = Path(str(resources.files("vicmpc.common") / "models" / f"{name}.xml"))
    if not path.exists():
        raise ModelError(
            f"no model named {name!r}: use 'fr3', 'mass1d' or the path of an MJCF file"
        )
    return path


@dataclass(frozen=True)
class RobotModel:
    """A robot as both libraries see it.

    Attributes:
        name: model name (``"fr3"``, ``"mass1d"``).
        path: the MJCF file both models were built from.
        mj_model: MuJoCo model (the emulated plant).
        pin_model: Pinocchio model (the controller's dynamics).
        ee_frame: Pinocchio frame id of the end-effector site ``ee``.
        tau_max: joint torque limits in [Nm] (from the motors' ``ctrlrange``; inf if unlimited).
        tau_rate_max: joint torque-rate limit in [Nm/s] (inf if none).
        dt: simulation step of the emulator in [s].
        q_min, q_max: joint ranges in [rad] ([m] on a slide) (n,), from the joints' ``range``;
            ±inf where a joint is unlimited.
        qd_max: joint velocity limits in [rad/s] ([m/s] on a slide) (n,); inf where unknown.
    """

    name: str
    path: Path
    mj_model: mujoco.MjModel
    pin_model: pin.Model
    ee_frame: int
    tau_max: np.ndarray
    tau_rate_max: float
    dt: float
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.pin_model.nv)


def load_robot(name: str = "fr3") -> RobotModel:
    """Load a robot model into MuJoCo and Pinocchio from the same MJCF file.

    Args:
        name: ``"fr3"``, ``"mass1d"`` or the path of an MJCF file with a site named ``ee``.
    """
    path = model_path(name)
    mj_model = mujoco.MjModel.from_xml_path(str(path))
    pin_model = pin.buildModelFromMJCF(str(path))
    if mj_model.nv != pin_model.nv:
        raise ModelError(
            f"{path}: MuJoCo sees {mj_model.nv} DoF, Pinocchio {pin_model.nv}; "
            "use hinge/slide joints only"
        )
    if not pin_model.existFrame(EE_SITE):
        raise ModelError(f"{path}: no site named {EE_SITE!r}; add one at the end-effector")
    n = mj_model.nv
    tau_max = np.full(n, np.inf)
    for a in range(mj_model.nu):
        joint = mj_model.actuator_trnid[a, 0]
        dof = mj_model.jnt_dofadr[joint]
        if mj_model.actuator_ctrllimited[a]:
            tau_max[dof] = float(np.max(np.abs(mj_model.actuator_ctrlrange[a])))
    if mj_model.nu != n:
        raise ModelError(f"{path}: needs one torque motor per joint ({mj_model.nu} for {n})")
    q_min, q_max = np.full(n, -np.inf), np.full(n, np.inf)
    for joint in range(mj_model.njnt):
        if mj_model.jnt_limited[joint]:
            dof = mj_model.jnt_dofadr[joint]
            q_min[dof], q_max[dof] = mj_model.jnt_range[joint]
    model_name = path.stem
    fr3 = model_name == "fr3"
    return RobotModel(
        name=model_name,
        path=path,
        mj_model=mj_model,
        pin_model=pin_model,
        ee_frame=pin_model.getFrameId(EE_SITE),
        tau_max=tau_max,
        tau_rate_max=FR3_TORQUE_RATE_LIMIT if fr3 else np.inf,
        dt=float(mj_model.opt.timestep),
        q_min=q_min,
        q_max=q_max,
        qd_max=FR3_VELOCITY_LIMITS.copy() if fr3 else np.full(n, np.inf),
    )
