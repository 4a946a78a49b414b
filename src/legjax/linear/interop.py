"""python-control objects of legjax's linearised loops and trajectories (`pip install -e '.[control]'`).

python-control has no pure time delay; legjax keeps its delays exact on the frequency response,
so the loop transfer function comes as a `control.FrequencyResponseData` (on which
`control.stability_margins` and `control.bode_plot` work) and the delay-free parts as
`control.StateSpace` models with the rollout's dt.
"""

from typing import NamedTuple

import numpy as np

from legjax.linear.frequency import frequency_grid, loop_response, transfer
from legjax.linear.model import Linearization, default_break

# ASCII names of the linear model's states, for python-control's signal names.
_ASCII = {"θ1": "theta1", "θ̇1": "dtheta1", "y": "y", "ẏ": "dy", "ŷ": "yhat", "ŷ'": "dyhat", "θ̂1": "theta1_model",
          "θ̂̇1": "dtheta1_model", "f_m": "f_m", "ξ": "xi", "c_f": "c_f"}  # fmt: skip


def _control():
    try:
        import control
    except ImportError:
        raise ImportError("legjax.linear.to_control and trajectory_response need python-control: pip install -e '.[control]'") from None
    return control


class ControlModels(NamedTuple):
    opened: object  # control.StateSpace: the opened one-step map (inputs w_<channel> and r, outputs v_<channel> and theta1)
    loop: object  # control.FrequencyResponseData: L(ω) broken at `break_at`, its delay exact
    plant: object | None  # FRD: the leg with the inner controller closed, from the SMC's θ1d* to θ1 (LADRC schemes)
    controller: object | None  # FRD: the LADRC (LESO, law, predictor with D'), from the measurement to θ1d*
    break_at: str


def state_labels(lin: Linearization) -> list[str]:
    return [_ASCII.get(name, name.replace("ẑ", "zhat")) for name in lin.states]


def to_control(lin: Linearization, break_at: str | None = None, omega=None) -> ControlModels:
    """The linearised loop as python-control objects. omega: the FRDs' frequencies (rad/s),
    default `linear.frequency_grid` (dense enough for python-control's spline through the delay's
    phase) up to where |L| has fallen below 0.01 for good. The plant and controller FRDs are the pieces of the loop broken at the command; where
    the predictor is the oracle (it reads the true θ1) the loop is not their series connection."""
    control = _control()
    name = default_break(lin) if break_at is None else break_at
    omega = _loop_band(lin, name) if omega is None else np.asarray(omega, dtype=float)
    n_c = len(lin.channels)
    theta = np.zeros((1, lin.A.shape[0]))
    theta[0, lin.states.index("θ1")] = 1.0
    opened = control.ss(
        lin.A, np.column_stack([lin.B, lin.E]), np.vstack([lin.C, theta]),
        np.block([[lin.D, lin.F[:, None]], [np.zeros((1, n_c + 1))]]), lin.dt,
        inputs=[f"w_{c}" for c in lin.channels] + ["r"], outputs=[f"v_{c}" for c in lin.channels] + ["theta1"],
        states=state_labels(lin), name="legjax_opened",
    )  # fmt: skip
    loop = control.FrequencyResponseData(loop_response(lin, omega, name), omega, name="legjax_loop")
    plant = controller = None
    if "command" in lin.channels:
        plant = control.FrequencyResponseData(transfer(lin, omega, "command", "encoder", closed=("encoder",)), omega, name="plant")
        inner = [c for c in ("predictor", "control") if c in lin.channels]
        controller = control.FrequencyResponseData(transfer(lin, omega, "measurement", "command", closed=inner), omega, name="controller")
    return ControlModels(opened, loop, plant, controller, name)


def _loop_band(lin: Linearization, break_at: str) -> np.ndarray:
    """`frequency_grid` up to twice the last frequency where |L| ≥ 0.01: every crossover and the
    peak sensitivity lie below it, and python-control's spline through 10⁵ points takes a minute."""
    omega = frequency_grid(lin)
    big = np.nonzero(np.abs(loop_response(lin, omega, break_at)) >= 0.01)[0]
    top = 2.0 * omega[big[-1]] if big.size else omega[-1]
    return omega[omega <= top]


def trajectory_response(traj) -> object:
    """A rollout's `Trajectory` as a control.TimeResponseData: outputs θ1, θ2, f (and their
    references as further outputs), inputs the applied torques τ1, τ2."""
    control = _control()
    t = np.asarray(traj.t)
    outputs = np.vstack([np.asarray(traj.theta).T, np.asarray(traj.f)[None], np.asarray(traj.theta_ref).T, np.asarray(traj.f_ref)[None]])
    return control.TimeResponseData(t, outputs, inputs=np.asarray(traj.tau_applied).T,
                                    output_labels=["theta1", "theta2", "f", "theta1_ref", "theta2_ref", "f_ref"],
                                    input_labels=["tau1", "tau2"], title="legjax rollout")  # fmt: skip
