"""The paper's experiment definition, in one leaf module: which frequencies and controllers are
compared, how the scenario files are named, and the identification excitations.

Everything that runs or writes the experiments reads them here: `pmp.paper` (compare),
`pmp.pipeline` (record, identify, compare) and the generator script `scenarios/generate.py`.
It imports only the model core (the controller modes) and the master's reference generators.
See docs/results.md for the experiments and docs/identification.md for the excitations.
"""
from cosim.references import Chirp, DampedSine, Sine
from fmus.pmp_model import MODES

FREQUENCIES = (1, 10, 50, 100)  # Hz: the paper's Tables 1-3
CONTROLLERS = tuple(MODES)  # icc, ibw_pid, ipi_pid, ibw_mrac, rdi_pid, rdi_mrac (modes 0-5)
NOISE = 0.01  # um: sensor noise of the virtual rig in every experiment (10 nm)
WAVES = {"sine": 2, "triangle": 3}  # tracking reference -> the paper's table
FIG15 = ("damped_sine", "damped_triangle")  # Fig. 15's complex references
ROBUSTNESS = ("drift", "disturbance", "noise")  # beyond the paper, at 20 Hz
FMUS = ("PmpPlant", "PmpController")  # the FMUs the experiments run (fmus.build.FMUS names)

# The identification excitations (section 2.2 and 2.3 of the paper), as the master's reference
# generators so that a recording scenario feeds the rig exactly these samples:
# - the BW identification sine u = 18 sin(2 pi t + 1.5 pi) + 18 V for 3 s (Sine's default
#   phase -pi/2 is 1.5 pi modulo 2 pi; the default offset is the amplitude);
# - the 1..100 Hz linear swept sine for 5 s, for the RLS of the linear block.
IDENT_SINE = Sine(amplitude=18.0, frequency=1.0)
IDENT_SINE_DURATION = 3.0
IDENT_SWEEP = Chirp(amplitude=18.0, frequency=1.0, frequency_end=100.0, duration=5.0)
IDENT_SWEEP_DURATION = 5.0
EXCITATIONS = {"sine_1hz": (IDENT_SINE, IDENT_SINE_DURATION),
               "sweep_1_100hz": (IDENT_SWEEP, IDENT_SWEEP_DURATION)}
# A stage of your own: a third excitation that covers its dynamics (docs/identification.md,
# "The wide chirp"). The sweep ends at 100 Hz, but a 50-100 Hz triangle's harmonics (150 ... 900
# Hz and on) reach the resonance (0.5-2 kHz) and the amplifier's and sensor's corners; fitted
# from 1-100 Hz alone, fn, zeta and the extra poles are extrapolated there. The chirp runs
# 1 Hz -> 3 kHz in 2 s about 18 V, its swing shrinking exponentially from 18 V (from rest at
# 0 V, as the others) to 2 V, so that at the resonance the stage moves some micrometres, not
# tens. Recorded by `pmp pipeline --plant/--bridge`, used by structure selection only: the
# paper's two excitations and `--structure rbw` stay as they are.
IDENT_WIDE = DampedSine(amplitude=18.0, amplitude_end=2.0, frequency=1.0, frequency_end=3000.0,
                        duration=2.0)
IDENT_WIDE_DURATION = 2.0
STAGE_EXCITATIONS = {**EXCITATIONS, "chirp_1_3000hz": (IDENT_WIDE, IDENT_WIDE_DURATION)}


def tracking_duration(f):
    """A tracking run at f Hz (Tables 1-3): one period to skip, then at least one period and
    0.05 s to measure."""
    return round(max(2.0 / f, 1.0 / f + 0.05), 6)


# ---- scenario files, relative to the scenarios folder -------------------------------------------
def table1_file(f):
    """Table 1 at f Hz: the platform against the identified model."""
    return f"table1/sine_{f}hz.toml"


def tracking_file(wave, f, controller):
    """Tables 2 (sine) and 3 (triangle)."""
    return f"tracking/{wave}_{f}hz_{controller}.toml"


def fig15_file(name, controller):
    return f"fig15/{name}_{controller}.toml"


def robustness_file(name, controller):
    return f"robustness/{name}_{controller}.toml"


def scenario_name(rel):
    """The `name` a scenario file states: its relative path without .toml, / as _."""
    return rel.removesuffix(".toml").replace("/", "_")
