"""The model core: every equation of the platform and its controllers, once (numpy/scipy only).

The FMUs ship this package in their resources as the top-level package `pmp_model`; inside
this repository it is `fmus.pmp_model`. It imports nothing of FMI, so use relative imports only.
"""
__version__ = "0.1.0"

from .bouc_wen import (BW_DEFAULTS, IBW_DEFAULTS, BoucWen, InverseBoucWen, bw_increment,
                       bw_increment_n, check_bw_parameters)
from .controllers import (MODE_LABELS, MODE_NAMES, MODES, MRAC, PID, Controller, LinearInverse,
                          mode_number, simulate_closed_loop)
from .creep import CreepInverse
from .linear import DT, FN_DEFAULT, ZETA_DEFAULT, LinearBlock
from .metrics import error_figures, max_error_percent, rms_error
from .plant import PlatformExtras, RBWPlant
# imported eagerly: a host that deletes an FMU's unzipped folder but keeps its modules would
# otherwise fail to find a submodule that was never imported (the DAQ FMU's loader)
from . import recording
from .prandtl_ishlinskii import (PI_DEFAULT_THRESHOLDS, PI_DEFAULT_WEIGHTS, PrandtlIshlinskii,
                                 fit_weights, play_operators, uniform_thresholds)
