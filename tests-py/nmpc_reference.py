#!/usr/bin/env python3
"""Independent NLP reference for the NMPC of subtrack (docs/nmpc.md, "The problem").

Generates a seeded set of follower problems (approach, crossing, charging, static and
walking-away persons; robot at rest and moving; person 1.6-6 m away, 0-1.5 m/s in any
direction) and solves exactly the documented OCP with CasADi + IPOPT from several
starting guesses (multi-start), keeping the best feasible local optimum. When no start
keeps the keep-out radius, it solves the max-min problem instead (maximise the least
distance to the predicted person within the input bounds and rates), and if that reaches
the radius the tracking OCP is solved again from the max-min plan.

Writes one line per problem (whitespace-separated numbers, header line first):
  id category yaw v_prev w_prev gx gy gyaw px py pvx pvy standoff
  infeasible cost min_distance starts_ok
`cost` is the OCP cost of the best feasible plan (nan when infeasible), `min_distance`
the least distance of that plan (or the max-min value when infeasible).

Used by core-nostd/tests/nmpc_reference.rs; the full set:
  SUBTRACK_NMPC_REFERENCE_FULL=1 cargo test -p subtrack-core --release --test nmpc_reference
"""

import argparse
import math
import sys

import casadi as ca
import numpy as np

# The OCP's parameters: NmpcParams::default() in core-nostd/src/nmpc/mod.rs.
N = 40
DT = 0.05
W_POSITION, W_HEADING, W_TERMINAL = 4.0, 0.5, 10.0
W_V, W_OMEGA, W_DV, W_DOMEGA = 0.05, 0.05, 20.0, 5.0
V_MIN, V_MAX, OMEGA_MAX = -0.5, 1.2, 1.5
DV_MAX, DOMEGA_MAX = 0.1, 0.15
STANDOFF_MARGIN = 0.05
FEAS_TOL = 1e-6

CATEGORIES = ["approach", "crossing", "charging", "static", "away", "any"]


def generate(count, seed):
    """The problem set: a list of dicts, reproducible from the seed."""
    rng = np.random.default_rng(seed)
    problems = []
    for i in range(count):
        cat = i % len(CATEGORIES)
        yaw = rng.uniform(-math.pi, math.pi)
        moving = rng.uniform() < 0.5
        v_prev = rng.uniform(0.0, 1.2) if moving else 0.0
        w_prev = rng.uniform(-1.0, 1.0) if moving else 0.0
        dist = rng.uniform(1.6, 6.0)
        bearing = yaw + rng.uniform(-math.pi, math.pi) * (0.5 if rng.uniform() < 0.7 else 1.0)
        px, py = dist * math.cos(bearing), dist * math.sin(bearing)
        towards = math.atan2(-py, -px)
        name = CATEGORIES[cat]
        if name == "approach":
            heading, speed = towards + rng.uniform(-0.35, 0.35), rng.uniform(0.3, 1.5)
        elif name == "crossing":
            side = 1.0 if rng.uniform() < 0.5 else -1.0
            heading = towards + side * (math.pi / 2 + rng.uniform(-0.35, 0.35))
            speed = rng.uniform(0.3, 1.5)
        elif name == "charging":
            heading, speed = towards + rng.uniform(-0.1, 0.1), rng.uniform(1.0, 1.5)
        elif name == "static":
            heading, speed = 0.0, 0.0
        elif name == "away":
            heading, speed = towards + math.pi + rng.uniform(-0.5, 0.5), rng.uniform(0.3, 1.5)
        else:
            heading, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 1.5)
        pvx, pvy = speed * math.cos(heading), speed * math.sin(heading)
        # The goal: the follow distance (or the standoff itself) short of the person on
        # the robot-person line, facing them, as the reference logic places it.
        follow = 2.0 if rng.uniform() < 0.7 else 1.5
        gx, gy = px - px / dist * follow, py - py / dist * follow
        gyaw = math.atan2(py, px)
        problems.append(
            dict(id=i, cat=cat, yaw=yaw, v_prev=v_prev, w_prev=w_prev, gx=gx, gy=gy,
                 gyaw=gyaw, px=px, py=py, pvx=pvx, pvy=pvy, standoff=1.5)
        )
    return problems


def sinc(a):
    taylor = 1 - a**2 / 6 + a**4 / 120 - a**6 / 5040
    return ca.if_else(ca.fabs(a) < 0.5, taylor, ca.sin(a) / ca.if_else(ca.fabs(a) < 0.5, 1.0, a))


# The problem data as NLP parameters: yaw, clamped previous input (v, w), goal (x, y),
# goal yaw unwrapped, person position and velocity, keep-out radius.
NP = 11


def ocp_parts(u, p):
    """States, cost J, rate rows and squared distances of docs/nmpc.md, symbolically."""
    yaw, v0, w0, gx0, gy0, psi_g, px, py, pvx, pvy = [p[i] for i in range(10)]
    x, y, th = 0.0, 0.0, yaw
    j, rates, d2 = 0, [], []
    prev = (v0, w0)
    for k in range(N):
        v, w = u[2 * k], u[2 * k + 1]
        a = w * DT / 2
        length = v * DT * sinc(a)
        x = x + length * ca.cos(th + a)
        y = y + length * ca.sin(th + a)
        th = th + w * DT
        t = DT * (k + 1)
        gx, gy = gx0 + pvx * t, gy0 + pvy * t
        m = W_TERMINAL if k == N - 1 else 1.0
        j += 0.5 * m * (W_POSITION * ((x - gx) ** 2 + (y - gy) ** 2) + W_HEADING * (th - psi_g) ** 2)
        j += 0.5 * (W_V * v**2 + W_OMEGA * w**2)
        j += 0.5 * (W_DV * (v - prev[0]) ** 2 + W_DOMEGA * (w - prev[1]) ** 2)
        rates += [v - prev[0], w - prev[1]]
        d2.append((x - (px + pvx * t)) ** 2 + (y - (py + pvy * t)) ** 2)
        prev = (v, w)
    return j, rates, d2


def build():
    """The two NLPs, built once: the OCP and the max-min problem."""
    u = ca.SX.sym("u", 2 * N)
    t = ca.SX.sym("t")
    p = ca.SX.sym("p", NP)
    j, rates, d2 = ocp_parts(u, p)
    radius = p[10]
    track = ca.nlpsol("s", "ipopt", {"x": u, "p": p, "f": j,
                                     "g": ca.vertcat(*rates, *[d - radius**2 for d in d2])}, OPTS)
    maxmin = ca.nlpsol("m", "ipopt", {"x": ca.vertcat(u, t), "p": p, "f": -t,
                                      "g": ca.vertcat(*rates, *[d - t for d in d2])}, OPTS)
    evaluate = ca.Function("e", [u, p], [j, ca.sqrt(ca.mmin(ca.vertcat(*d2)))])
    return track, maxmin, evaluate


def params(pr):
    a0 = clamped_prev(pr)
    return [pr["yaw"], a0[0], a0[1], pr["gx"], pr["gy"], goal_yaw(pr), pr["px"], pr["py"],
            pr["pvx"], pr["pvy"], pr["standoff"] + STANDOFF_MARGIN]


def goal_yaw(pr):
    d = (pr["gyaw"] - pr["yaw"] + math.pi) % (2 * math.pi) - math.pi
    return pr["yaw"] + d


def clamped_prev(pr):
    return (min(max(pr["v_prev"], V_MIN), V_MAX), min(max(pr["w_prev"], -OMEGA_MAX), OMEGA_MAX))


LBX = [V_MIN, -OMEGA_MAX] * N
UBX = [V_MAX, OMEGA_MAX] * N
RATE_LB = [-DV_MAX, -DOMEGA_MAX] * N
RATE_UB = [DV_MAX, DOMEGA_MAX] * N


def starts(pr):
    """Initial guesses: hold, brake, reverse, forward, and turning either way."""
    a0 = clamped_prev(pr)
    guesses = []
    for v_goal, w_goal in [(a0[0], a0[1]), (0, 0), (V_MIN, 0), (V_MAX, 0), (0.6, 1.2),
                           (0.6, -1.2), (V_MIN, 1.2), (V_MIN, -1.2)]:
        u = []
        v, w = a0
        for _ in range(N):
            v = min(max(v_goal, v - DV_MAX), v + DV_MAX)
            w = min(max(w_goal, w - DOMEGA_MAX), w + DOMEGA_MAX)
            u += [v, w]
        guesses.append(u)
    return guesses


OPTS = {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": 1e-10,
        "ipopt.constr_viol_tol": 1e-9, "ipopt.max_iter": 500, "ipopt.sb": "yes"}


def admissible(pr, us):
    prev = clamped_prev(pr)
    for k in range(N):
        v, w = us[2 * k], us[2 * k + 1]
        if not (V_MIN - FEAS_TOL <= v <= V_MAX + FEAS_TOL and abs(w) <= OMEGA_MAX + FEAS_TOL):
            return False
        if abs(v - prev[0]) > DV_MAX + FEAS_TOL or abs(w - prev[1]) > DOMEGA_MAX + FEAS_TOL:
            return False
        prev = (v, w)
    return True


def solve_tracking(nlp, pr, guesses):
    """Best feasible local optimum of the OCP over the starts: (cost, dmin, u) or None."""
    track, _, evaluate = nlp
    p = params(pr)
    best = None
    for u0 in guesses:
        r = track(x0=u0, p=p, lbx=LBX, ubx=UBX, lbg=RATE_LB + [0.0] * N, ubg=RATE_UB + [ca.inf] * N)
        us = np.array(r["x"]).ravel()
        c, d = (float(v) for v in evaluate(us, p))
        if not admissible(pr, us) or d < p[10] - 1e-5:
            continue
        if best is None or c < best[0]:
            best = (c, d, us)
    return best


def solve_maxmin(nlp, pr, guesses):
    """Max-min distance plan over the starts: (value, u)."""
    _, maxmin, evaluate = nlp
    p = params(pr)
    best = (-1.0, None)
    for u0 in guesses:
        d0 = float(evaluate(u0, p)[1])
        r = maxmin(x0=list(u0) + [d0**2], p=p, lbx=LBX + [0.0], ubx=UBX + [ca.inf],
                   lbg=RATE_LB + [0.0] * N, ubg=RATE_UB + [ca.inf] * N)
        us = np.array(r["x"]).ravel()[:-1]
        d = float(evaluate(us, p)[1])
        if admissible(pr, us) and d > best[0]:
            best = (d, us)
    return best


def solve(nlp, pr):
    guesses = starts(pr)
    radius = pr["standoff"] + STANDOFF_MARGIN
    tr = solve_tracking(nlp, pr, guesses)
    if tr is None:
        d, um = solve_maxmin(nlp, pr, guesses)
        if um is not None and d >= radius - 1e-5:
            tr = solve_tracking(nlp, pr, [list(um)] + guesses[:2])
        if tr is None:
            return True, float("nan"), d, 0
    return False, tr[0], tr[1], 1


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=500)
    ap.add_argument("--seed", type=int, default=15)
    ap.add_argument("--every", type=int, default=1, help="solve every k-th problem only")
    ap.add_argument("--range", default=None, help="only problems with ids in [a, b), as a:b")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    problems = generate(args.count, args.seed)[:: args.every]
    if args.range:
        a, b = (int(x) for x in args.range.split(":"))
        problems = [p for p in problems if a <= p["id"] < b]
    keys = ["id", "cat", "yaw", "v_prev", "w_prev", "gx", "gy", "gyaw", "px", "py", "pvx", "pvy", "standoff"]
    nlp = build()
    with open(args.out + ".part", "w") as f:
        f.write(" ".join(keys + ["infeasible", "cost", "min_distance", "starts_ok"]) + "\n")
        for pr in problems:
            infeasible, cost, dmin, ok = solve(nlp, pr)
            vals = [repr(float(pr[k])) if k not in ("id", "cat") else str(pr[k]) for k in keys]
            f.write(" ".join(vals + [str(int(infeasible)), repr(cost), repr(dmin), str(ok)]) + "\n")
            f.flush()
    import os
    os.replace(args.out + ".part", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
