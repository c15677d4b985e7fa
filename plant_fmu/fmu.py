"""Run the plant FMU from Python.

:class:`PlantFMU` owns one FMU instance (FMI 2.0 or 3.0, through fmpy) for
its whole life: sweeps call :meth:`reset` or restore a saved state instead of
re-instantiating. What differs between the FMI versions is one adapter class
each (:class:`_Fmi2`, :class:`_Fmi3`), chosen when the FMU is opened. The hot
path (set inputs, step, read outputs) calls the binary's C functions (fmpy's
``dll``) with ctypes buffers allocated once; every other call goes through
fmpy, which checks its status.
"""

from __future__ import annotations

import ctypes
import pathlib
import shutil
import tempfile
from typing import Iterable, Mapping, NamedTuple, Sequence

import numpy as np

from plant_fmu import variables as V
from plant_fmu.errors import PlantFmuError
from plant_fmu.reference import Params

REPO_ROOT = pathlib.Path(__file__).resolve().parent.parent
DEFAULT_BUILD_DIR = REPO_ROOT / "build"


class PlantError(PlantFmuError, RuntimeError):
    """The FMU refused a call or could not be loaded."""

    exit_code = 1
    label = "plant error"


def fmu_path(fmi_version: int = 3, build_dir: pathlib.Path | None = None) -> pathlib.Path:
    """Path of the built FMU; raises :class:`PlantError` naming ``make fmu`` if missing."""
    if fmi_version not in (2, 3):
        raise PlantError(f"fmi_version must be 2 or 3, not {fmi_version!r}")
    path = (build_dir or DEFAULT_BUILD_DIR) / f"{V.MODEL_IDENTIFIER}_fmi{fmi_version}.fmu"
    if not path.exists():
        raise PlantError(f"{path} does not exist: run `make fmu` first")
    return path


class CApi(NamedTuple):
    """The FMU instance's hot C functions, for a compiled loop that calls them
    itself (:mod:`hil.engine.native`): addresses, the instance, the value references
    of the 4 inputs and of the outputs read each step."""

    fmi_version: int
    instance: int
    set_real: int  # fmi2SetReal / fmi3SetFloat64
    get_real: int  # fmi2GetReal / fmi3GetFloat64
    do_step: int  # fmi2DoStep / fmi3DoStep
    input_vrs: tuple[int, ...]
    output_vrs: tuple[int, ...]


class _Fmi2:
    """FMI 2.0 co-simulation: the calls :class:`PlantFMU` makes."""

    version = 2

    def __init__(self, fmu):
        self.fmu, self.instance = fmu, fmu.component
        dll = fmu.dll
        self.c_set, self.c_get, self.c_step = dll.fmi2SetReal, dll.fmi2GetReal, dll.fmi2DoStep

    def set_inputs(self, vrs, values, n: int) -> int:
        return self.c_set(self.instance, vrs, n, values)

    def get_outputs(self, vrs, values, n: int) -> int:
        return self.c_get(self.instance, vrs, n, values)

    def do_step(self, t_s: float, h_s: float) -> int:
        return self.c_step(self.instance, t_s, h_s, 1)

    def initialize(self, start_time_s: float, real_vrs, reals, bool_vrs, bools) -> None:
        self.fmu.setupExperiment(startTime=start_time_s)
        self.fmu.setReal(real_vrs, reals)
        self.fmu.setBoolean(bool_vrs, bools)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def get_reals(self, vrs) -> list[float]:
        return self.fmu.getReal(vrs)

    def get_integers(self, vrs) -> list[int]:
        return self.fmu.getInteger(vrs)


class _Fmi3:
    """FMI 3.0 co-simulation: the calls of :class:`_Fmi2`, the FMI 3 way."""

    version = 3

    def __init__(self, fmu):
        self.fmu, self.instance = fmu, fmu.component
        dll = fmu.dll
        self.c_set, self.c_get, self.c_step = dll.fmi3SetFloat64, dll.fmi3GetFloat64, dll.fmi3DoStep
        self._flag, self._t = ctypes.c_bool(), ctypes.c_double()  # outputs of fmi3DoStep nobody reads
        self._flag_ref, self._t_ref = ctypes.byref(self._flag), ctypes.byref(self._t)

    def set_inputs(self, vrs, values, n: int) -> int:
        return self.c_set(self.instance, vrs, n, values, n)

    def get_outputs(self, vrs, values, n: int) -> int:
        return self.c_get(self.instance, vrs, n, values, n)

    def do_step(self, t_s: float, h_s: float) -> int:
        b = self._flag_ref
        return self.c_step(self.instance, t_s, h_s, True, b, b, b, self._t_ref)

    def initialize(self, start_time_s: float, real_vrs, reals, bool_vrs, bools) -> None:
        self.fmu.setFloat64(real_vrs, reals)
        self.fmu.setBoolean(bool_vrs, bools)
        self.fmu.enterInitializationMode(startTime=start_time_s)
        self.fmu.exitInitializationMode()

    def get_reals(self, vrs) -> list[float]:
        return self.fmu.getFloat64(vrs)

    def get_integers(self, vrs) -> list[int]:
        return self.fmu.getInt32(vrs)


class PlantFMU:
    """One instance of the flexible-joint arm FMU.

    ``step(i1_a, i2_a, d_theta1_rad, d_omega1_rad_s)`` advances by ``step_s``
    with the inputs held and returns the 8 states. Time is
    ``start + n_steps * step_s``, never a running sum.
    """

    #: outputs read after every step, in this order
    STEP_OUTPUTS: tuple[str, ...] = V.STATE_NAMES

    def __init__(self, path: pathlib.Path | str | None = None, fmi_version: int = 3,
                 step_s: float = 0.001, params: Params | Mapping[str, float] | None = None,
                 x0: Sequence[float] | None = None, gravity_on: bool = True,
                 outputs: Iterable[str] | None = None):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        path = pathlib.Path(path) if path else fmu_path(fmi_version)
        try:
            self.model_description = read_model_description(str(path))
        except Exception as e:  # fmpy raises bare Exceptions for broken files
            raise PlantError(f"{path}: not a readable FMU ({e})") from e
        self.fmi_version = int(self.model_description.fmiVersion[0])
        self._unzip_dir = tempfile.mkdtemp(prefix="flexarm-fmu-")
        extract(str(path), self._unzip_dir)
        cls = FMU2Slave if self.fmi_version == 2 else FMU3Slave
        token = self.model_description.guid  # fmpy keeps the FMI 3 instantiationToken here too
        self._fmu = cls(unzipDirectory=self._unzip_dir, modelIdentifier=V.MODEL_IDENTIFIER,
                        instanceName="plant", guid=token)
        self._fmu.instantiate()
        self._vr = {v.name: v.valueReference for v in self.model_description.modelVariables}
        self.step_s = float(step_s)
        self.output_names = tuple(outputs) if outputs else self.STEP_OUTPUTS
        n_in, n_out = len(V.INPUT_NAMES), len(self.output_names)
        self._in_vr = (ctypes.c_uint32 * n_in)(*[self._vr[n] for n in V.INPUT_NAMES])
        self._in_val = (ctypes.c_double * n_in)()
        self._out_vr = (ctypes.c_uint32 * n_out)(*[self._vr[n] for n in self.output_names])
        self._out_val = (ctypes.c_double * n_out)()
        self._out_np = np.frombuffer(self._out_val, dtype=np.float64)
        self._calls = _Fmi2(self._fmu) if self.fmi_version == 2 else _Fmi3(self._fmu)
        self.reset(params=params, x0=x0, gravity_on=gravity_on)

    # -- lifecycle -----------------------------------------------------------------
    def reset(self, params: Params | Mapping[str, float] | None = None, x0: Sequence[float] | None = None,
              gravity_on: bool = True, start_time_s: float = 0.0) -> np.ndarray:
        """Back to initialisation with new parameters and initial state; returns x0."""
        if getattr(self, "_initialized", False):
            self._fmu.reset()
        if isinstance(params, Params):
            values = params.as_dict()
        else:
            values = dict(Params().as_dict(), **(params or {}))
        gravity_on = bool(values.pop("gravity_on", 1.0)) and gravity_on
        unknown = sorted(set(values) - set(self._vr))
        if unknown:
            raise PlantError(f"unknown plant parameter(s): {', '.join(unknown)}")
        x0 = np.zeros(8) if x0 is None else np.asarray(x0, dtype=float)
        if x0.shape != (8,):
            raise PlantError(f"x0 must have 8 elements, got shape {x0.shape}")
        for k, v in zip(V.STATE_NAMES, x0):
            values[f"{k}_start"] = float(v)
        names = list(values)
        from fmpy.fmi1 import FMICallException

        try:
            self._calls.initialize(start_time_s, [self._vr[n] for n in names], [float(values[n]) for n in names],
                                   [self._vr["gravity_on"]], [gravity_on])
        except FMICallException as e:  # a parameter out of range: the FMU's log line names it
            self._initialized = True  # the instance needs a reset before the next try
            raise PlantError(f"the FMU refused its parameters ({e}); its log above names the parameter") from None
        self._initialized = True
        self.start_time_s = start_time_s
        self.n_steps = 0
        self.params = values
        return x0.copy()

    def close(self) -> None:
        if getattr(self, "_fmu", None) is not None:
            try:
                self._fmu.terminate()
            except Exception:
                pass
            self._fmu.freeInstance()
            self._fmu = None
        if getattr(self, "_unzip_dir", None):
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            self._unzip_dir = None

    def __enter__(self) -> "PlantFMU":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- stepping ------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self.start_time_s + self.n_steps * self.step_s

    def step(self, i1_a: float, i2_a: float, d_theta1_rad: float = 0.0, d_omega1_rad_s: float = 0.0) -> np.ndarray:
        """One communication step with the inputs held; returns a view of the outputs."""
        t = self.time_s
        self._set_inputs(i1_a, i2_a, d_theta1_rad, d_omega1_rad_s, t)
        self._do_step(t, self.step_s)
        self.n_steps += 1
        return self._read_outputs()

    def step_split(self, before_a: tuple[float, float], after_a: tuple[float, float], switch_fraction: float,
                   d_theta1_rad: float = 0.0, d_omega1_rad_s: float = 0.0) -> np.ndarray:
        """One communication step in which the currents change from ``before_a``
        to ``after_a`` at ``switch_fraction`` (in (0, 1)) of the step: a
        command that arrives between two samples (fractional latency)."""
        if not 0.0 < switch_fraction < 1.0:
            raise PlantError(f"switch_fraction must be in (0, 1), got {switch_fraction}")
        t = self.time_s
        t_switch = t + switch_fraction * self.step_s
        t_next = self.start_time_s + (self.n_steps + 1) * self.step_s
        self._set_inputs(before_a[0], before_a[1], d_theta1_rad, d_omega1_rad_s, t)
        self._do_step(t, t_switch - t)
        self._set_inputs(after_a[0], after_a[1], d_theta1_rad, d_omega1_rad_s, t_switch)
        self._do_step(t_switch, t_next - t_switch)
        self.n_steps += 1
        return self._read_outputs()

    def step_segments(self, schedule, d_theta1_rad: float = 0.0, d_omega1_rad_s: float = 0.0) -> np.ndarray:
        """One communication step with the currents switching several times:
        ``schedule`` is ((0.0, (i1, i2)), (f1, (i1, i2)), ...), fractions of
        the step, increasing, each pair held from its fraction on. One pair is
        :meth:`step`, two are :meth:`step_split` (the same FMU calls)."""
        if len(schedule) == 1:
            return self.step(*schedule[0][1], d_theta1_rad, d_omega1_rad_s)
        if len(schedule) == 2:
            return self.step_split(schedule[0][1], schedule[1][1], schedule[1][0], d_theta1_rad, d_omega1_rad_s)
        fracs = [f for f, _ in schedule]
        if fracs[0] != 0.0 or any(not a < b for a, b in zip(fracs, fracs[1:])) or fracs[-1] >= 1.0:
            raise PlantError(f"schedule fractions must start at 0 and increase below 1, got {fracs}")
        t0 = self.time_s
        ends = [t0 + f * self.step_s for f in fracs[1:]] + [self.start_time_s + (self.n_steps + 1) * self.step_s]
        t = t0
        for (_, (i1, i2)), t_end in zip(schedule, ends):
            self._set_inputs(i1, i2, d_theta1_rad, d_omega1_rad_s, t)
            self._do_step(t, t_end - t)
            t = t_end
        self.n_steps += 1
        return self._read_outputs()

    def _set_inputs(self, i1_a, i2_a, d_theta1_rad, d_omega1_rad_s, t) -> None:
        v = self._in_val
        v[0], v[1], v[2], v[3] = i1_a, i2_a, d_theta1_rad, d_omega1_rad_s
        status = self._calls.set_inputs(self._in_vr, v, 4)
        if status:
            raise PlantError(f"setting the inputs failed at t = {t:.6f} s (status {status}); see the FMU log")

    def _do_step(self, t: float, h: float) -> None:
        status = self._calls.do_step(t, h)
        if status > 1:
            raise PlantError(f"DoStep failed at t = {t:.6f} s (status {status}); see the FMU log")

    def _read_outputs(self) -> np.ndarray:
        n = len(self._out_val)
        status = self._calls.get_outputs(self._out_vr, self._out_val, n)
        if status:
            raise PlantError(f"reading the outputs failed at t = {self.time_s:.6f} s (status {status})")
        return self._out_np

    def c_api(self) -> CApi:
        """The hot C functions and this instance, for a compiled loop (see :class:`CApi`)."""
        c = self._calls
        return CApi(c.version, c.instance, ctypes.cast(c.c_set, ctypes.c_void_p).value,
                    ctypes.cast(c.c_get, ctypes.c_void_p).value, ctypes.cast(c.c_step, ctypes.c_void_p).value,
                    tuple(self._in_vr), tuple(self._out_vr))

    def get(self, names: Sequence[str]) -> dict[str, float]:
        """Read any Real/Integer outputs by name."""
        real = [n for n in names if V.BY_NAME[n].kind == "Real"]
        out: dict[str, float] = {}
        if real:
            out.update(zip(real, self._calls.get_reals([self._vr[n] for n in real])))
        ints = [n for n in names if V.BY_NAME[n].kind == "Integer"]
        if ints:
            out.update(zip(ints, self._calls.get_integers([self._vr[n] for n in ints])))
        return out

    # -- FMU state -----------------------------------------------------------------
    def save_state(self):
        """An opaque FMU state; pass it to :meth:`restore_state`."""
        return (self._fmu.getFMUState(), self.n_steps, self.start_time_s)

    def restore_state(self, saved) -> None:
        s, self.n_steps, self.start_time_s = saved
        self._fmu.setFMUState(s)

    def free_state(self, saved) -> None:
        self._fmu.freeFMUState(saved[0])
