"""Compiled functions called through their addresses (controllers/native.py): the same results and
exceptions as a direct call, the arrays lent (no reference left behind), a clear error instead of
a call with arguments of other types, and the row step compiled once: the steps above it hold no
copy of it."""

import struct
import sys

import numpy as np
import pytest
from numba import njit, types

from conftest import ROOT
from controllers import AgentController, kernels, native
from dacdr.assembly import build_setup
from dacdr.config import load_experiment


@njit
def _weighted(a, w, k):
    """sum_j w_j a_j over the first k entries, and a[0] set to that sum; raises where k < 0."""
    if k < 0:
        raise ValueError("k must not be negative")
    s = 0.0
    for j in range(k):
        s += w[j] * a[j]
    a[0] = s
    return np.int64(round(s))


@njit
def _through(fn, a, w, k):
    return native.call(fn, (a, w, k))


_SIG = (types.float64[::1], types.float64[::1], types.int64)


def test_a_call_through_the_address_is_the_direct_call():
    fn = native.native(_weighted, _SIG)
    a, w = np.arange(1.0, 6.0), np.array([2.0, 0.5, 1.0, 3.0, 0.25])
    b = a.copy()
    assert _through(fn, a, w, 4) == _weighted(b, w, 4) == round(2 * 1 + 0.5 * 2 + 3 + 3 * 4)
    np.testing.assert_array_equal(a, b)                  # the callee wrote into the caller's array
    assert a[0] == 18.0


def test_an_exception_of_the_callee_reaches_the_caller():
    fn = native.native(_weighted, _SIG)
    with pytest.raises(ValueError, match="k must not be negative"):
        _through(fn, np.ones(3), np.ones(3), -1)


def test_the_arrays_are_lent_and_come_back_with_their_reference_counts():
    fn = native.native(_weighted, _SIG)
    a, w = np.ones(4), np.ones(4)
    before = sys.getrefcount(a), sys.getrefcount(w)
    for _ in range(100):
        _through(fn, a, w, 4)
    assert (sys.getrefcount(a), sys.getrefcount(w)) == before


def test_arguments_of_other_types_are_refused_not_called():
    fn = native.native(_weighted, _SIG)
    with pytest.raises(RuntimeError, match="other types than it was compiled for"):
        _through(fn, np.ones(3, np.float32), np.ones(3), 2)
    with pytest.raises(RuntimeError, match="other types"):
        _through(native.NONE, np.ones(3), np.ones(3), 2)     # no function: refused before any call
    with pytest.raises(TypeError, match="not int64"):
        native.native(njit(lambda x: x * 0.5), (types.float64,))


def _controllers():
    setup = build_setup(load_experiment(ROOT / "experiments" / "paper" / "case2.toml").resolve())
    pr = setup.protocol
    return AgentController(pr, np.zeros((pr.k, pr.p)), setup.graph.in_degree), pr


def _ir(dispatcher) -> str:
    """The LLVM module of each version of ``dispatcher`` (compiled here, not read from numba's
    cache), optimised, with what it links: a linked function's body is in there (inlined or not)."""
    return "\n".join(cres.library.get_llvm_str() for cres in dispatcher.overloads.values())


def _hex(x: float) -> str:
    return "0x%016X" % struct.unpack("<Q", struct.pack("<d", x))[0]


def test_a_caller_holds_no_copy_of_a_function_it_calls_through_its_address():
    fn = native.native(_weighted, _SIG)
    direct = njit(lambda a, w, k: _weighted(a, w, k))
    through = njit(_through.py_func)
    assert direct(np.ones(3), np.ones(3), 3) == through(fn, np.ones(3), np.ones(3), 3) == 3
    assert "k must not be negative" in _ir(direct)            # a direct call links the callee (its message)
    assert "k must not be negative" not in _ir(through)


def test_the_row_step_is_compiled_once_and_the_steps_above_it_hold_no_copy():
    ctrl, pr = _controllers()
    st = ctrl.stepper(0.01, threads=1)
    assert st.rows.fn != 0
    assert st.rows.key in [native.key_of(s) for s in kernels.advance_rows.signatures]
    Q, XI, INB, DEG = ctrl.q.copy(), np.zeros((pr.k, pr.n)), np.zeros((pr.k, pr.P)), np.asarray(ctrl.deg, float)
    serial = njit(error_model="numpy", nogil=True)(kernels.advance_serial.py_func)     # compiled here, inspectable
    assert serial(kernels.NO_JOB, st, Q, 0.0, 0.01, XI, INB, DEG) == -1
    Q2 = ctrl.q.copy()
    assert kernels.advance_rows(st, Q2, 0.0, 0.01, XI, INB, DEG, 0, pr.k) == -1
    np.testing.assert_array_equal(Q, Q2)                # through the address: the direct call's numbers
    # the 2-stage Radau IIA coefficient a11 = 5/12 of the row step's Newton iteration is not in the
    # serial step's code (it is in the code of a function that calls the row step directly, 1 MB of
    # it): the serial step calls the row step, it does not hold it
    text = _ir(serial)
    assert "define" in text and _hex(5 / 12) not in text
    # a stepper without its row step is refused, not called
    with pytest.raises(RuntimeError, match="other types"):
        kernels.advance_serial(kernels.NO_JOB, kernels.Stepper(*st[:-1], native.NONE), Q, 0.0, 0.01, XI, INB, DEG)


@pytest.mark.parametrize("given, level", [(None, 1), ("3", 3), ("0", 0)])
def test_dacdr_compiles_at_its_optimisation_level_unless_numba_opt_is_set(given, level, tmp_path):
    """Importing dacdr sets numba's LLVM optimisation level to 1 where NUMBA_OPT is not set (in
    the environment, which numba reads at every compile and the processes dacdr starts
    inherit); a level the user set is kept.  numba imported first, its cache folder stays the
    one of these sources after a compile (which reads the environment again), for what is
    imported after it too."""
    import os
    import subprocess
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_OPT"}
    if given is not None:
        env["NUMBA_OPT"] = given
    code = ("import numba, os, dacdr, subprocess, sys\n"
            "from numba import njit\n"
            "njit(lambda x: x + 1)(1)\n"
            "child = subprocess.run([sys.executable, '-c', 'import os; print(os.environ[\"NUMBA_OPT\"])'],"
            " capture_output=True, text=True).stdout.strip()\n"
            "from controllers.numba_cache import configure\n"
            "from dacdr.testbed import loop\n"
            "folder = os.path.join(os.environ['NUMBA_CACHE_DIR'], configure().rpartition(os.sep)[2])\n"
            "print(int(numba.config.OPT), child, numba.config.CACHE_DIR == folder,"
            " loop.run_periods._cache._cache_path.startswith(folder + os.sep))")
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [str(level), str(level), "True", "True"]
