"""The C flight software's controller through ctypes (the back-to-back tests; no compiler needed to import).

:class:`CController` mirrors :class:`flight_controller.controller.SwitchedLPVController`'s interface
(``reset``, ``set_reference``, ``step`` returning the same fields) on ``libhsvfsw.so`` and the tables
of :mod:`hsv.fsw.export`.
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import numpy as np

from hsv.fsw.build import LIBRARY


class Output(ctypes.Structure):
    """``hsv_output`` of ``flight_controller/fsw/include/hsv_fsw.h`` (field for field)."""

    _fields_ = [
        ("phi", ctypes.c_double), ("delta_e_rad", ctypes.c_double),
        ("mode", ctypes.c_int32), ("mode_proposed", ctypes.c_int32), ("waiting", ctypes.c_int32),
        ("switches", ctypes.c_int32),
        ("weights", ctypes.c_double * 6),
        ("dwell_elapsed_s", ctypes.c_double), ("lyapunov", ctypes.c_double),
        ("reference_altitude_ft", ctypes.c_double), ("reference_velocity_ftps", ctypes.c_double),
        ("commanded_altitude_ft", ctypes.c_double), ("commanded_velocity_ftps", ctypes.c_double),
        ("saturated_phi", ctypes.c_int32), ("saturated_delta_e", ctypes.c_int32),
        ("integrator_frozen", ctypes.c_int32),
        ("filter_input", ctypes.c_double * 2),
        ("t_portion_switches", ctypes.c_int32),
        ("t_portion_elapsed_s", ctypes.c_double),
        ("switch_allowed", ctypes.c_int32), ("level", ctypes.c_int32),
        ("level_value", ctypes.c_double),
    ]


class FswError(RuntimeError):
    """The library refused the tables, a state or a reference (the message is the library's)."""


def load_library(path: Path = LIBRARY) -> Any:
    """``libhsvfsw.so`` with its functions' signatures declared."""
    lib = ctypes.CDLL(str(path))
    lib.hsv_sizeof_tables.restype = ctypes.c_size_t
    lib.hsv_sizeof_ctrl.restype = ctypes.c_size_t
    lib.hsv_sizeof_output.restype = ctypes.c_size_t
    lib.hsv_tables_parse.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_char_p,
                                     ctypes.c_size_t]
    lib.hsv_ctrl_init.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.hsv_ctrl_reset.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                   ctypes.POINTER(ctypes.c_double)]
    lib.hsv_ctrl_set_reference.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int,
                                           ctypes.c_char_p, ctypes.c_size_t]
    lib.hsv_ctrl_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.POINTER(ctypes.c_double),
                                  ctypes.POINTER(Output)]
    lib.hsv_select_level.argtypes = [ctypes.POINTER(ctypes.c_double), ctypes.c_int, ctypes.c_int, ctypes.c_double]
    if lib.hsv_sizeof_output() != ctypes.sizeof(Output):
        raise FswError(f"hsv_output is {lib.hsv_sizeof_output()} bytes in the library, {ctypes.sizeof(Output)} here")
    return lib


class CController:
    """The C controller on a table file's bytes (the Python controller's interface)."""

    def __init__(self, tables: bytes, library: Any | None = None) -> None:
        self.lib = library if library is not None else load_library()
        self._tables = ctypes.create_string_buffer(int(self.lib.hsv_sizeof_tables()))
        self._ctrl = ctypes.create_string_buffer(int(self.lib.hsv_sizeof_ctrl()))
        err = ctypes.create_string_buffer(256)
        rc = self.lib.hsv_tables_parse(tables, len(tables), self._tables, err, len(err))
        if rc != 0:
            raise FswError(f"tables refused ({rc}): {err.value.decode()}")
        self.lib.hsv_ctrl_init(self._ctrl, self._tables)
        self._x = (ctypes.c_double * 9)()
        self._out = Output()

    def reset(self, t_s: float, x: Any, *, reference: tuple[float, float] | None = None) -> None:
        """As :meth:`SwitchedLPVController.reset`."""
        self._x[:] = [float(v) for v in np.asarray(x, dtype=float)]
        ref = None if reference is None else (ctypes.c_double * 2)(float(reference[0]), float(reference[1]))
        if self.lib.hsv_ctrl_reset(self._ctrl, float(t_s), self._x, ref) != 0:
            raise FswError("reset refused a non-finite state")

    def set_reference(self, altitude_ft: float, velocity_ftps: float, *, rate_limited: bool = False) -> str | None:
        """As :meth:`SwitchedLPVController.set_reference`: None when accepted, else the reason."""
        why = ctypes.create_string_buffer(256)
        rc = self.lib.hsv_ctrl_set_reference(self._ctrl, float(altitude_ft), float(velocity_ftps), int(rate_limited),
                                             why, len(why))
        return None if rc == 0 else why.value.decode()

    def step(self, t_s: float, x: Any) -> Output:
        """One control period (the returned structure is reused by the next call)."""
        self._x[:] = [float(v) for v in np.asarray(x, dtype=float)]
        if self.lib.hsv_ctrl_step(self._ctrl, float(t_s), self._x, ctypes.byref(self._out)) != 0:
            raise FswError("step refused a non-finite state")
        return self._out
