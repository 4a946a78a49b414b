"""Controllers of the paper: MPC (Eqs. 13-17), SMC (18-19), LADRC (23-27) and the Smith predictor
(29-30); and legjax's receding-horizon MPC (rhmpc), the fair MPC baseline the paper lacks."""

from legjax.controllers.ladrc import (
    LADRCGains,
    LADRCSMCGains,
    controller_gains,
    ladrc_control,
    leso_discrete,
    observer_gains,
)
from legjax.controllers.mpc import MPCGains, mpc_gains_from_horizon, mpc_torque
from legjax.controllers.rhmpc import RHMPCGains, rhmpc_command
from legjax.controllers.smc import SMCGains, sliding_surface, smc_torque
from legjax.controllers.smith_predictor import PREDICTORS, smith_measurement
