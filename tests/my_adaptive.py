"""The built-in adaptive protocol (controllers/paper.py) written again as a user would, from
docs/protocols.md: the same equations, so the same numbers (tests/test_custom_protocol.py, and
benchmarks/bench_custom_protocol.py against the built-in)."""

from controllers import Output, Param, Protocol, State, mv, quad, uniform


def theta_rate(theta, alpha, xi, e, Acl, BK, Pinv):
    r = e - xi
    return mv(Acl, theta) + (alpha + quad(r, Pinv)) * mv(BK, r)            # (18) with (20)


def alpha_rate(alpha, b, xi, e, Gamma, k, sigma):
    return k * quad(e - xi, Gamma) - k * sigma * (alpha - b)               # (19)


def b_rate(alpha, b, filter_rate):
    return filter_rate * (alpha - b)                                       # (21)


def z_rate(z, xi, e, S, L, LA, LBK, c, observer):
    return mv(S, z + mv(L, xi)) - mv(LA, xi) - c * mv(LBK, e) if observer else 0.0 * z   # (7)


def estimate(z, xi, L):
    return z + mv(L, xi)


class MyAdaptive(Protocol):
    """The paper's adaptive protocol, (17)-(21) with (7), written as a user would."""

    sends = "theta"
    theta = State("n", initial=uniform(-10.0, 10.0), rate=theta_rate)
    alpha = State(initial=uniform(3.0, 10.0), rate=alpha_rate)
    b = State(initial=uniform(0.0, 2.0), rate=b_rate)
    z = State("s", initial=uniform(-10.0, 10.0), linear=True, rate=z_rate)
    dhat = Output("s", estimate, when="observer")

    k = Param(1.0, per_agent=True, gt=0.0)
    sigma = Param(0.5, per_agent=True, ge=0.0)
    filter_rate = Param(1.0, per_agent=True, gt=0.0)
    observer = Param(True)

    def constants(A, B, K, L, c):
        BK = B @ K
        return {"Acl": A + c * BK, "BK": BK, "LA": L @ A, "LBK": L @ BK}

    def control(theta, z, xi, K, F, L, c, observer):
        u = c * mv(K, theta)
        return u - mv(F, estimate(z, xi, L)) if observer else u
