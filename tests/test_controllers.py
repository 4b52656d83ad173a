"""The compiled controller step (controllers.kernels) against the numpy path, on the paper's protocols."""

import copy
import tomllib

import numpy as np
import pytest

from controllers import AgentController, kernels
from dacdr.config import parse_experiment
from dacdr.faults.network import Network
from dacdr.faults.sensing import Sensing
from dacdr.plants.linear_sampled import LinearSampledPlant
from dacdr.assembly import build_setup, initial_q

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba not installed")


def _messages(ctrl, net, xi):
    """The inbox of every follower: the weighted sum of its in-neighbours' messages."""
    if ctrl.protocol.P == 0:
        return np.zeros((ctrl.protocol.k, 0))
    return net.inbox(ctrl.message(xi))


def _loop(setup, periods, dt=1e-3):
    """Run the numpy-path controllers on the linear-sampled plant; return the controller, xi and
    the inbox of the last period."""
    g = setup.graph
    ctrl = AgentController(setup.protocol, initial_q(setup), g.in_degree, backend="numpy")
    plant, sens, net = LinearSampledPlant(setup, dt), Sensing(g), Network(g)
    for _ in range(periods):
        xF, xL = plant.measure()
        xi = sens.xi(xF, xL)
        inbox = _messages(ctrl, net, xi)
        plant.apply(ctrl.control(xi, inbox))
        plant.advance(dt)
        ctrl.advance(dt, xi, inbox)
    xF, xL = plant.measure()
    xi = sens.xi(xF, xL)
    return ctrl, xi, _messages(ctrl, net, xi)


def _setup(paper_dir, case):
    doc = tomllib.loads((paper_dir / f"{case}.toml").read_text())
    return build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear-sampled"))


@pytest.mark.parametrize("case", ["case1", "case2", "case2_nofilter", "baseline_lv"])
def test_compiled_step_equals_numpy_step(paper_dir, case):
    """One period of 1 ms and one of 0.1 ms from the same state (after 50 periods, past the
    splitting of the first ones; 1 for [30]): the compiled per-agent step (Newton on the states
    not declared linear, the observer's z solved apart) and the numpy fleet step (Newton on every
    state at once) agree to 1e-11 relative to 1 + |q| (Newton to 1e-12; measured ~1e-13).  [30]'s
    alpha' is constant over a period, so its Newton needs one iteration and a check; Newton to
    1e-9 there, whose inputs are ~1e5."""
    setup = _setup(paper_dir, case)
    # [30] without thrust saturation diverges on linear-sampled at 1 kHz within 5 ms (its input
    # bursts): take its state before that
    ctrl, xi, inbox = _loop(setup, 1 if case == "baseline_lv" else 50)
    tol, agree = (1e-9, 1e-8) if case == "baseline_lv" else (1e-12, 1e-11)
    for dt in (1e-3, 1e-4):
        q0 = ctrl.q.copy()
        out = {}
        for backend in ("numpy", "compiled"):
            c = AgentController(setup.protocol, q0, setup.graph.in_degree, backend=backend, newton_tol=tol)
            assert c.backend == backend
            c.advance(dt, xi, inbox)
            assert c.splits == 0
            out[backend] = c.q
        assert not np.array_equal(out["numpy"], q0)
        scale = 1.0 + np.abs(q0)
        assert np.max(np.abs(out["compiled"] - out["numpy"]) / scale) < agree, (case, dt)


def test_compiled_step_splits_only_the_agents_that_need_it(paper_dir):
    """At t = 0 of case 2 (beta in the thousands) a 1 ms period needs substeps; two followers
    are put on their quasi-steady state (e_i = xi_i, beta_i = 0) and take it whole, with the
    same result as alone, while the others split."""
    setup = _setup(paper_dir, "case2")
    ctrl, xi, inbox = _loop(setup, 0)
    q = ctrl.q.copy()
    deg = setup.graph.in_degree
    theta = setup.protocol.layout.slices()["theta"]
    q[:2, theta] = (inbox[:2] + xi[:2]) / deg[:2, None]
    ctrl.q = q
    c = AgentController(setup.protocol, ctrl.q, deg, backend="compiled")
    c.advance(1e-3, xi, inbox)
    split = c.kernel["splits"]
    assert np.all(split[:2] == 0) and np.all(split[2:] == 1)
    assert np.all(np.isfinite(c.q))
    for i in np.flatnonzero(split == 0):
        one = AgentController(setup.protocol.subset([i]), ctrl.q[[i]], setup.graph.in_degree[[i]],
                              backend="compiled")
        one.advance(1e-3, xi[[i]], inbox[[i]])
        np.testing.assert_array_equal(one.q[0], c.q[i])


def test_the_backend_is_named(paper_dir):
    setup = _setup(paper_dir, "case2")
    with pytest.raises(ValueError, match="backend should be 'compiled' or 'numpy': got 'fortran'"):
        AgentController(setup.protocol, initial_q(setup), setup.graph.in_degree, backend="fortran")


@pytest.mark.threads
@pytest.mark.xdist_group("threads")
@pytest.mark.parametrize("periods", [0, 50])
def test_shared_step_equals_the_serial_step(paper_dir, periods):
    """The step shared by numba's threads in chunks of agents, alone and with a C function run
    beside it on one of them (as a plant's physics is), gives the serial step of all agents
    bit for bit (agents are independent within a period), the stiff first period included;
    the C function runs as often as asked."""
    from numba import carray, cfunc, types

    @cfunc(types.void(types.voidptr, types.voidptr))
    def count(a, b):
        c = carray(a, (1,), np.int64)
        c[0] += 1

    setup = _setup(paper_dir, "case2")
    ctrl, xi, inbox = _loop(setup, periods)
    pr, deg = setup.protocol, setup.graph.in_degree
    serial = AgentController(pr, ctrl.q, deg, backend="compiled")
    serial.kernel["threads"] = 1
    serial.advance(1e-3, xi, inbox)
    calls = np.zeros(1, np.int64)
    for beside in (None, (count.address, calls.ctypes.data, 0, 7)):
        shared = AgentController(pr, ctrl.q, deg, backend="compiled")
        shared.kernel["threads"] = kernels.threads()
        shared.advance(1e-3, xi, inbox, beside=beside)
        np.testing.assert_array_equal(shared.q, serial.q)
        np.testing.assert_array_equal(shared.kernel["iters"], serial.kernel["iters"])
        assert shared.splits == serial.splits == (1 if periods == 0 else 0)
    assert calls[0] == 7
    # without a compiled step to share (numpy backend) the function runs before the step
    slow = AgentController(pr, ctrl.q, deg, backend="numpy")
    slow.advance(1e-3, xi, inbox, beside=(count.address, calls.ctypes.data, 0, 3))
    assert calls[0] == 10


@pytest.mark.parametrize("case", ["case1", "case2", "case2_nofilter", "case1_noobserver", "baseline_lv"])
def test_compiled_output_and_sensing_equal_the_papers_equations_and_scipy(paper_dir, case):
    """The compiled message and output equal (3)/(17) and [30]'s (NOTES §9) written out by the
    test in numpy (tests/paper_equations.py), to 1e-13; the compiled sensing and message sums
    equal scipy's sparse products."""
    from paper_equations import equations
    setup = _setup(paper_dir, case)
    ctrl, xi, inbox = _loop(setup, 1 if case == "baseline_lv" else 20)
    mine = equations(setup)
    states = setup.protocol.unpack(ctrl.q)
    e = ctrl.combination(xi, inbox)
    ref = mine.control(states, xi, e)
    np.testing.assert_allclose(ctrl.control(xi, inbox), ref, rtol=1e-13, atol=1e-13 * np.max(np.abs(ref)))
    ref = mine.message(states, xi)
    np.testing.assert_allclose(ctrl.message(xi), ref, rtol=1e-13, atol=1e-13 * (1 + np.max(np.abs(ref))))
    assert setup.protocol.P == {"baseline_lv": 3}.get(case, 6)
    plant = LinearSampledPlant(setup, 1e-3)
    xF, xL = plant.measure()
    sens, net = Sensing(setup.graph), Network(setup.graph)
    np.testing.assert_allclose(sens.xi(xF, xL), sens.L1 @ xF + sens.L2 @ xL, rtol=1e-14, atol=1e-12)
    m = ctrl.message(xi)
    np.testing.assert_allclose(net.inbox(m), net.A_FF @ m, rtol=1e-14, atol=1e-12)


def test_compiled_trajectory_keeps_newton_matrices_and_follows_the_numpy_path(paper_dir):
    """From case 2's state after 50 periods (past the first periods, where the numpy path splits
    the whole fleet's period and the compiled one only the agents that need it: different
    substeps, so different roundings), 250 more periods with each backend closing the loop on its
    own copy of the linear-sampled plant.  The compiled step keeps each agent's Newton matrix
    across periods (rebuilding it when the iteration slows), as the numpy path keeps the fleet's;
    the trajectories agree within the sum of the periods' Newton tolerances (1e-11 each)."""
    setup = _setup(paper_dir, "case2")
    g, pr = setup.graph, setup.protocol
    start = AgentController(pr, initial_q(setup), g.in_degree, backend="numpy")
    plant0, sens, net = LinearSampledPlant(setup, 1e-3), Sensing(g), Network(g)

    def run(ctrl, plant, periods):
        for _ in range(periods):
            xF, xL = plant.measure()
            xi = sens.xi(xF, xL)
            inbox = _messages(ctrl, net, xi)
            plant.apply(ctrl.control(xi, inbox))
            plant.advance(1e-3)
            ctrl.advance(1e-3, xi, inbox)

    run(start, plant0, 50)
    qs = {}
    for backend in ("numpy", "compiled"):
        ctrl = AgentController(pr, start.q, g.in_degree, backend=backend)
        run(ctrl, copy.deepcopy(plant0), 250)
        assert ctrl.splits == 0
        qs[backend] = ctrl.q
        if backend == "compiled":
            assert np.sum(ctrl.kernel["store"][5] == 1e-3) >= 3   # most agents end on a kept matrix
    # each period's Newton stops within 1e-11: at most their sum over 250 periods (measured 4.9e-10)
    assert np.max(np.abs(qs["compiled"] - qs["numpy"]) / (1.0 + np.abs(qs["numpy"]))) < 250 * 1e-11


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_own_integration_error_is_small_against_the_sampled_data_error(paper_dir, monkeypatch, case):
    """The controllers integrate their own states over a period in one Radau step unless Newton
    asks for substeps.  Against the same loop with every period crossed in 16 and in 128 held-input
    substeps (at 1 kHz 4 and 16; converged: the two agree to within 1 % of the sampled-data error,
    measured 0.0003-0.16 %), that changes the positions by less than 15 % of their sampled-data error
    to the continuous reference (first 3 s on linear-sampled; measured 4.2 % and 8.7 % at 100 Hz,
    9.0 % and 5.1 % at 1 kHz, for case 1 and 2): what a sampled run differs by is the sampling, not
    the controllers' integration of their own states."""
    from dacdr.runner import simulate
    doc = tomllib.loads((paper_dir / f"{case}.toml").read_text())
    doc["experiment"].update(duration=3.0, log_rate=100.0)
    ref, _ = simulate(build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear")))
    scale = np.max(np.abs(ref["x"][..., :3]))
    whole = AgentController.advance
    for rate, fine in ((100.0, (16, 128)), (1000.0, (4, 16))):
        doc["experiment"].update(physics_rate=1000.0, control_rate=rate)
        x = {}
        for n in (1,) + fine:
            def advance(self, dt, xi, inbox, *, deg=None, beside=None, t=0.0, n=n):
                assert beside is None                      # linear-sampled runs nothing beside the step
                for j in range(n):
                    whole(self, dt / n, xi, inbox, deg=deg, t=t + j * dt / n)
            monkeypatch.setattr(AgentController, "advance", advance)
            out, info = simulate(build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant="linear-sampled")))
            assert info["diverged"] is None
            x[n] = out["x"][..., :3]
        converged = x[fine[1]]
        sampling = np.max(np.abs(converged - ref["x"][..., :3])) / scale
        assert np.max(np.abs(x[fine[0]] - converged)) / scale < 0.01 * sampling, rate     # converged
        assert np.max(np.abs(x[1] - converged)) / scale < 0.15 * sampling, rate


def test_a_coupling_gain_twice_the_papers_still_follows_the_continuous_reference(paper_dir, monkeypatch):
    """Case 1's static protocol at rho = 60 (the paper's 32; a campaign's seed whose errors at t = 0
    make beta some 2000): the stiff start needs substeps finer than 1 ms / 4096 (with that floor
    the run stops at t = 0), and with the default floor the 1 kHz linear-sampled run follows the
    continuous reference to 1 % of x's largest entry over 5 s (measured 0.64 %; 0.61 % at the
    paper's rho)."""
    import controllers.agent as agent
    from dacdr.runner import simulate
    doc = tomllib.loads((paper_dir / "case1.toml").read_text())
    doc["experiment"].update(duration=5.0, log_rate=100.0)
    doc["protocol"]["rho"] = 60.0
    seed = 8597659618385908031

    def run(plant):
        return simulate(build_setup(parse_experiment(copy.deepcopy(doc)).resolve(plant=plant, seed=seed)))
    ref, _ = run("linear")
    out, info = run("linear-sampled")
    assert info["diverged"] is None and info["controller_split_periods"] > 0
    assert np.max(np.abs(out["x"] - ref["x"])) / np.max(np.abs(ref["x"])) < 0.01
    monkeypatch.setattr(agent, "FINEST_SUBSTEP", 1e-3 / 4096)
    _, shallow = run("linear-sampled")
    assert shallow["diverged"].startswith("unstable in the control period from t = 0 s: follower "), shallow["diverged"]
