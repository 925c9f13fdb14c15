"""Fixed-step implicit integrator for the stiff circuit: BDF2 with a simplified Newton iteration.

z_{n+1} - gamma h f(z_{n+1}) = psi,  variable-step BDF2 (step ratio w = h_n / h_{n-1}):
gamma = (1 + w)/(1 + 2w),  psi = ((1 + w)^2 z_n - w^2 z_{n-1})/(1 + 2w); the first step is
backward Euler. The iteration matrix I - gamma h J (finite-difference Jacobian, LU with partial
pivoting) is kept across steps and refreshed only when Newton converges slowly, which makes a
step cost about two right-hand-side evaluations. A step whose simplified iteration fails even
with a fresh Jacobian gets one full Newton iteration (the Jacobian of every iterate) before the
caller retries the interval in sub-steps (:func:`_full_newton`). A-stable and strongly damping
on the stiff modes (small pilot volumes, end stops), second order on the slow ones.

Integrator state lives in plain arrays (see :func:`new_state`) so the same compiled step serves
the batch loop (:mod:`plant.solve.batch`) and the stepwise :class:`plant.model.Plant`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from plant.circuit import evaluate, wheel_outputs
from plant.layout import INPUT, N_OUTPUTS, N_STATES, STATE, STATE_SCALE
from plant.params import ix

_NTOL, _NMAX = ix("integrator.newton_tolerance"), ix("integrator.max_newton")

# meta slots
M_HPREV, M_GH, M_FRESH, M_REFRESH, M_NSTEP, M_NRHS, M_NJAC, M_NFAIL, M_HAVEPREV, M_THETA = range(10)
_THETA_FULL = 0.3  # refactor at the next iterate when the last contraction was slower
M_NFULL = 11  # steps that the full Newton iteration (_full_newton) solved
N_META = 12  # slot 10 is spare for the caller (batch.M_CODE)


W_COLOUR = 6  # work row: colour of each Jacobian column (Curtis-Powell-Reid groups)
W_PATTERN = 7  # work rows 7 .. 7+n: the Jacobian's sparsity pattern (1.0 = may be non-zero)

_COLOURING: np.ndarray | None = None


def jacobian_pattern(n_probe: int = 96, seed: int = 0) -> np.ndarray:
    """Structural sparsity of d f / d z of :func:`plant.circuit.evaluate` (bool, n x n).

    Found by forward differences at ``n_probe`` random states spread over several decades
    around the circuit's initial state, the cut-off valve anywhere between closed and open,
    random inputs, with the default parameters and again with every catalogue effect at the
    middle of its range (an effect can add a dependence, e.g. the priority valve's limit cycle
    on its phase). An entry is in the pattern if any probe moved it.
    """
    from plant.circuit import oil_inputs
    from plant.effects import CATALOGUE, COUNT_PARAMS
    from plant.layout import N_INPUTS
    from plant.params import load_params
    from plant.solve.initial_state import initial_state

    base = load_params()
    over: dict[str, float] = {}
    for e in CATALOGUE.values():
        for prm in e.params:
            if "{channel}" not in prm.key:
                mid = 0.5 * (prm.min + prm.max)
                over[prm.key] = float(round(mid)) if prm.name in COUNT_PARAMS else mid
    n = N_STATES
    rng = np.random.default_rng(seed)
    pat = np.zeros((n, n), dtype=bool)
    f0 = np.zeros(n)
    fp = np.zeros(n)
    aux = np.zeros(N_OUTPUTS)
    z_set = initial_state(base)
    for params in (base, load_params(overrides=over)):
        P = params.array()
        for _ in range(n_probe):
            z = z_set + STATE_SCALE * rng.normal(0.0, 1.0, n) * rng.choice([0.1, 1.0, 10.0, 100.0])
            z[STATE.cutoff_opening] = rng.uniform(0.0, 1.0)
            u = np.zeros(N_INPUTS)
            u[INPUT.spool_setpoint] = rng.uniform(-5e-3, 5e-3)
            u[INPUT.engine_speed] = rng.uniform(50.0, 250.0)
            u[INPUT.nu], u[INPUT.rho], u[INPUT.mu_ref] = oil_inputs(rng.uniform(283.15, 363.15), P)
            u[INPUT.cutoff_target] = float(rng.integers(0, 2))
            u[INPUT.hsu_flow] = rng.normal(0.0, 1e-5)
            u[INPUT.vehicle_speed] = rng.uniform(-3.0, 3.0)
            u[INPUT.shaft_angle] = rng.uniform(0.0, 2.0 * np.pi)
            evaluate(z, u, P, f0, aux)
            for j in range(n):
                zp = z.copy()
                zp[j] += 1e-7 * (abs(z[j]) + STATE_SCALE[j])
                evaluate(zp, u, P, fp, aux)
                pat[:, j] |= fp != f0
    return pat


def column_colouring(pattern: np.ndarray) -> np.ndarray:
    """Greedy colouring of the Jacobian's columns: no two columns of one colour share a row.

    Columns of one colour are perturbed together, so a Jacobian costs (colours + 1) right-hand
    sides instead of n + 1 (Curtis, Powell and Reid 1974).
    """
    n = pattern.shape[1]
    colour = -np.ones(n, dtype=np.int64)
    for j in range(n):
        used = {colour[k] for k in range(j) if np.any(pattern[:, j] & pattern[:, k])}
        c = 0
        while c in used:
            c += 1
        colour[j] = c
    return colour


def _colouring() -> np.ndarray:
    """Work rows W_COLOUR.. for this circuit (computed once per process)."""
    global _COLOURING
    if _COLOURING is None:
        pat = jacobian_pattern()
        rows = np.zeros((1 + N_STATES, N_STATES))
        rows[0] = column_colouring(pat)
        rows[1:] = pat
        _COLOURING = rows
    return _COLOURING


#: Where each array of :func:`new_state` lies in its one float64 buffer ``buf`` (offset, size;
#: in their order there): a compiled caller takes the buffer and makes the views itself
#: (:func:`state_views`), one argument where there were seven (each array argument of a
#: compiled call costs its unboxing, and after a pause its cache misses: docs/realtime.md).
_SIZES = (
    ("z", N_STATES),
    ("z_prev", N_STATES),
    ("lu", N_STATES * N_STATES),
    ("meta", N_META),
    ("work", (W_PATTERN + N_STATES) * N_STATES),
    ("backup", 2 * N_STATES),
    ("aux", N_OUTPUTS),
)
_AT = {}
_o = 0
for _name, _n in _SIZES:
    _AT[_name] = (_o, _n)
    _o += _n
BUF_SIZE = _o
_Z, _ZP, _LU, _META, _WORK, _BACKUP, _AUX = (_AT[n][0] for n, _ in _SIZES)


def new_state(z0: np.ndarray) -> dict:
    """Arrays holding the integrator's memory for the state vector ``z0``: views of one
    buffer (``buf``, :data:`_SIZES`), ``piv`` apart (int64)."""
    n = N_STATES
    buf = np.zeros(BUF_SIZE)
    st = {"buf": buf}
    for name, (o, size) in _AT.items():
        st[name] = buf[o : o + size]
    st["lu"] = st["lu"].reshape(n, n)
    st["work"] = st["work"].reshape(W_PATTERN + n, n)
    st["backup"] = st["backup"].reshape(2, n)
    st["z"][:] = z0
    st["z_prev"][:] = z0
    st["work"][W_COLOUR:] = _colouring()
    st["piv"] = np.zeros(n, dtype=np.int64)
    return st


@njit(cache=True, inline="always")
def state_views(buf):
    """The arrays of :func:`new_state` from its buffer: ``(z, z_prev, lu, meta, work, aux,
    backup)``."""
    n = N_STATES
    z = buf[_Z : _Z + n]
    z_prev = buf[_ZP : _ZP + n]
    lu = buf[_LU : _LU + n * n].reshape((n, n))
    meta = buf[_META : _META + N_META]
    work = buf[_WORK : _WORK + (W_PATTERN + n) * n].reshape((W_PATTERN + n, n))
    backup = buf[_BACKUP : _BACKUP + 2 * n].reshape((2, n))
    aux = buf[_AUX : _AUX + N_OUTPUTS]
    return z, z_prev, lu, meta, work, aux, backup


@njit(cache=True)
def _lu_factor(a: np.ndarray, piv: np.ndarray) -> None:
    n = a.shape[0]
    for k in range(n):
        p = k
        m = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > m:
                m = abs(a[i, k])
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = tmp
        d = a[k, k]
        if d == 0.0:
            d = 1e-300
            a[k, k] = d
        for i in range(k + 1, n):
            a[i, k] /= d
            f = a[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]


@njit(cache=True)
def _lu_solve(a: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:
    n = a.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= a[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= a[i, j] * b[j]
        b[i] = s / a[i, i]


@njit(cache=True)
def _refactor(z, u, P, gh, lu, piv, f0, zp, fp, aux, work):
    """lu <- LU(I - gh J(z)), J by forward differences around f0 = f(z); returns the number of
    right-hand sides it evaluated.

    With a column colouring in ``work`` (rows W_COLOUR, W_PATTERN..) the columns of one colour
    are perturbed together and each entry is read from the row its column alone can move; the
    entries are the same numbers as column-by-column differences when the pattern holds every
    dependence. Without one (colour row all zero for n > 1 means "none"), column by column.
    """
    n = z.shape[0]
    evaluate(z, u, P, f0, aux)
    ncol = 0
    for j in range(n):
        c = int(work[W_COLOUR, j])
        if c + 1 > ncol:
            ncol = c + 1
    if ncol <= 1 and n > 1:
        ncol = 0  # no colouring given: one column at a time
    if ncol == 0:
        for j in range(n):
            for i in range(n):
                zp[i] = z[i]
            dj = 1e-7 * (abs(z[j]) + STATE_SCALE[j])
            zp[j] = z[j] + dj
            evaluate(zp, u, P, fp, aux)
            for i in range(n):
                lu[i, j] = -gh * (fp[i] - f0[i]) / dj
    else:
        for c in range(ncol):
            for i in range(n):
                zp[i] = z[i]
            for j in range(n):
                if int(work[W_COLOUR, j]) == c:
                    zp[j] = z[j] + 1e-7 * (abs(z[j]) + STATE_SCALE[j])
            evaluate(zp, u, P, fp, aux)
            for j in range(n):
                if int(work[W_COLOUR, j]) == c:
                    dj = 1e-7 * (abs(z[j]) + STATE_SCALE[j])
                    for i in range(n):
                        d = (fp[i] - f0[i]) if work[W_PATTERN + i, j] > 0.0 else 0.0
                        lu[i, j] = -gh * d / dj
    for i in range(n):
        lu[i, i] += 1.0
    _lu_factor(lu, piv)
    return (ncol if ncol > 0 else n) + 1


@njit(cache=True)
def _correct(zn, f, g, psi, gh, lu, piv, tol):
    """One Newton correction of the BDF2 residual g = zn - gh f(zn) - psi (``f`` holds f(zn)):
    zn <- zn - M^-1 g with the factored iteration matrix M = I - gh J in ``lu``; returns the
    largest correction in units of the tolerance (inf where one is not finite)."""
    n = zn.shape[0]
    for i in range(n):
        g[i] = zn[i] - gh * f[i] - psi[i]
    _lu_solve(lu, piv, g)
    err = 0.0
    for i in range(n):
        zn[i] -= g[i]
        e = abs(g[i]) / (tol * (STATE_SCALE[i] + abs(zn[i])))
        if not np.isfinite(e):
            err = np.inf  # never a converged iterate
        elif e > err:
            err = e
    return err


@njit(cache=True)
def _full_newton(z, z_prev, lu, piv, meta, work, aux, u, P, w, gh, psi):
    """The last try of a step whose simplified Newton iteration failed: Newton's method with
    the Jacobian of every iterate, from the predictor; True when it converged (the iterate in
    work[3]).

    The simplified iteration keeps the Jacobian of the predictor. Where the solution lies
    across a kink of the right-hand side from it (the priority spool onto or off its stroke
    stop, the LS pick-up changing sides with the EHPV spool near neutral), that Jacobian lacks
    or has a term the solution's does not, and the iteration cycles between two points however
    often it is refreshed at the predictor; with the Jacobian of each iterate it converges once
    the iterates are on the solution's side. An iteration that refactors costs a Jacobian (a
    coloured finite difference, its right-hand side at the iterate being the residual's) and an
    LU; one that contracted by ``_THETA_FULL`` or better keeps that Jacobian for the next (60 s
    of the paper case's hold: Jacobians at every iterate leave 1 of the 361 failed steps, at
    0.3 11, with a quarter fewer Jacobians in all; docs/experiments/plant_step_numerics.py).
    """
    n = z.shape[0]
    f = work[0]
    g = work[1]
    zn = work[3]
    zp = work[4]
    fp = work[5]
    tol = P[_NTOL]
    max_it = 2 * int(P[_NMAX])
    if meta[M_HAVEPREV] > 0.0:
        for i in range(n):
            zn[i] = z[i] + w * (z[i] - z_prev[i])
    else:
        for i in range(n):
            zn[i] = z[i]
    err_old = 1e300
    refresh = True
    for it in range(max_it):
        if refresh:
            n_rhs = _refactor(zn, u, P, gh, lu, piv, f, zp, fp, aux, work)  # f = f(zn)
            meta[M_NJAC] += 1.0
            meta[M_NRHS] += n_rhs
        else:
            evaluate(zn, u, P, f, aux)
            meta[M_NRHS] += 1.0
        err = _correct(zn, f, g, psi, gh, lu, piv, tol)
        if not np.isfinite(err):
            break
        if err <= 1e-2:
            meta[M_GH] = gh
            meta[M_NFULL] += 1.0
            return True
        if it > 0:
            theta = err / err_old
            if theta < 0.9 and err * theta / (1.0 - theta) <= 1.0:
                meta[M_GH] = gh
                meta[M_THETA] = theta if theta > 1e-3 else 1e-3
                meta[M_NFULL] += 1.0
                return True
            refresh = theta >= _THETA_FULL
        err_old = err
    meta[M_REFRESH] = 1.0  # lu is at the last iterate: the next try refactors
    return False


@njit(cache=True)
def step(z, z_prev, lu, piv, meta, work, aux, h, u, P):
    """Advance ``z`` (in place) by one step ``h`` with inputs ``u``.

    Returns 0 when Newton converged (z updated), 1 when it did not, 2 when the iterate is not
    finite (z unchanged in both cases; the iterate stays in work[3]).
    """
    n = z.shape[0]
    f = work[0]
    g = work[1]
    psi = work[2]
    zn = work[3]
    zp = work[4]
    fp = work[5]
    tol = P[_NTOL]
    max_it = int(P[_NMAX])
    w = 0.0
    if meta[M_HAVEPREV] > 0.0:
        w = h / meta[M_HPREV]
        gamma = (1.0 + w) / (1.0 + 2.0 * w)
        a0 = (1.0 + w) * (1.0 + w) / (1.0 + 2.0 * w)
        a1 = w * w / (1.0 + 2.0 * w)
        for i in range(n):
            psi[i] = a0 * z[i] - a1 * z_prev[i]
            zn[i] = z[i] + w * (z[i] - z_prev[i])  # linear predictor
    else:
        gamma = 1.0
        for i in range(n):
            psi[i] = z[i]
            zn[i] = z[i]
    gh = gamma * h
    # a slightly different gamma*h (grid round-off, step ratio) leaves the simplified Newton
    # convergent: refactor only for a real change or when convergence asked for it
    # refactored here, at the predictor: a failed first attempt then had the very Jacobian a
    # restart would make (see the end of the attempt loop)
    fresh_here = False
    if abs(gh - meta[M_GH]) > 0.05 * gh or meta[M_REFRESH] > 0.0:
        n_rhs = _refactor(zn, u, P, gh, lu, piv, f, zp, fp, aux, work)
        meta[M_GH] = gh
        meta[M_FRESH] = 1.0
        meta[M_REFRESH] = 0.0
        meta[M_NJAC] += 1.0
        meta[M_NRHS] += n_rhs
        fresh_here = True
    converged = False
    err_first = 0.0  # the first iterate's error of the first attempt
    for attempt in range(3):
        if attempt > 0:
            # restart from the predictor with a fresh Jacobian
            if meta[M_HAVEPREV] > 0.0:
                for i in range(n):
                    zn[i] = z[i] + w * (z[i] - z_prev[i])
            else:
                for i in range(n):
                    zn[i] = z[i]
            n_rhs = _refactor(zn, u, P, gh, lu, piv, f, zp, fp, aux, work)
            meta[M_FRESH] = 1.0
            meta[M_NJAC] += 1.0
            meta[M_NRHS] += n_rhs
        err_old = 1e300
        for it in range(max_it):
            evaluate(zn, u, P, f, aux)
            meta[M_NRHS] += 1.0
            err = _correct(zn, f, g, psi, gh, lu, piv, tol)
            if it == 0 and attempt == 0:
                err_first = err
            if not np.isfinite(err):
                break
            # Hairer-Wanner test: the remaining error of a linearly converging iteration is
            # about err * theta / (1 - theta); a stale Jacobian must not fake convergence
            if it == 0:
                # first iterate: use the contraction rate seen at the last step (Hairer's eta)
                th = meta[M_THETA]
                if err <= 1e-2 or (th > 0.0 and th < 0.5 and err * th / (1.0 - th) <= 0.5):
                    converged = True
                    break
            else:
                theta = err / err_old
                meta[M_THETA] = theta if theta > 1e-3 else 1e-3
                if theta >= 0.9:
                    break
                if err * theta / (1.0 - theta) <= 1.0:
                    converged = True
                    if it >= 3:
                        meta[M_REFRESH] = 1.0
                    break
            err_old = err
        if converged:
            break
        if meta[M_FRESH] > 0.0 and attempt > 0:
            break
        if attempt == 0 and fresh_here:
            # The restart would refactor at the same predictor, the same Jacobian, and repeat
            # these iterations; only its first-iterate test differs, through the contraction
            # rate this attempt left in meta. Where that test fails too it would fail as this
            # one did: stop here with the same state (the restart's cost saved, its result
            # unchanged). Where it passes, the restart is made.
            th = meta[M_THETA]
            if not (
                err_first <= 1e-2 or (th > 0.0 and th < 0.5 and err_first * th / (1.0 - th) <= 0.5)
            ):
                break
        meta[M_FRESH] = 0.0
    for i in range(n):
        if not np.isfinite(zn[i]):
            return 2  # non-finite: no smaller step can help
    if not converged:
        converged = _full_newton(z, z_prev, lu, piv, meta, work, aux, u, P, w, gh, psi)
    if not converged:
        meta[M_NFAIL] += 1.0
        return 1
    for i in range(n):
        z_prev[i] = z[i]
        z[i] = zn[i]
    meta[M_HPREV] = h
    meta[M_HAVEPREV] = 1.0
    meta[M_NSTEP] += 1.0
    meta[M_FRESH] = 0.0
    # aux holds the outputs of the last Newton iterate (within the Newton tolerance of z)
    wheel_outputs(aux, P)
    return 0


@njit(cache=True)
def advance(z, z_prev, lu, piv, meta, work, aux, h, u, P, backup):
    """One step h; if Newton fails, retry the interval with 2, 4, ... 1024 sub-steps.

    Returns 0 on success, 2 when the state went non-finite, 1 when Newton failed even with
    1024 sub-steps (divergence in both cases).
    """
    n = z.shape[0]
    st = step(z, z_prev, lu, piv, meta, work, aux, h, u, P)
    if st == 0:
        return 0
    if st == 2:
        return 2
    for i in range(n):
        backup[0, i] = z[i]
        backup[1, i] = z_prev[i]
    hprev = meta[M_HPREV]
    have = meta[M_HAVEPREV]
    m = 2
    while m <= 1024:
        ok = True
        for _ in range(m):
            st = step(z, z_prev, lu, piv, meta, work, aux, h / m, u, P)
            if st == 2:
                return 2
            if st != 0:
                ok = False
                break
        if ok:
            meta[M_REFRESH] = 1.0  # back to the full step size: refactor
            return 0
        for i in range(n):
            z[i] = backup[0, i]
            z_prev[i] = backup[1, i]
        meta[M_HPREV] = hprev
        meta[M_HAVEPREV] = have
        m *= 2
    # accept nothing: report divergence with the last iterate in work[3]
    return 1


@njit(cache=True)
def advance_steps(z, z_prev, lu, piv, meta, work, aux, h, nsteps, u, P, backup):
    """``nsteps`` steps of ``h`` at constant inputs, in one compiled call.

    Before each step the pump shaft angle advances by the engine speed times the step (the
    ripple phase), as the stepwise caller would do. Returns ``(code, done)``: the
    :func:`advance` code of the last step tried (0 = all well) and the number of steps
    completed; the arrays hold the state after the last completed step.
    """
    for k in range(nsteps):
        u[INPUT.shaft_angle] = u[INPUT.shaft_angle] + u[INPUT.engine_speed] * h
        code = advance(z, z_prev, lu, piv, meta, work, aux, h, u, P, backup)
        if code != 0:
            return code, k
    return 0, nsteps
