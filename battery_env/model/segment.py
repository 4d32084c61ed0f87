"""The compiled loop of a long step: a whole constant-current segment in one kernel call.

:func:`run` is the internal-step loop of :func:`battery_env.model.longstep.integrate` for the
compiled engine, with the same arithmetic and decisions: the step length clamps, the checked
step (:func:`~battery_env.model.kernel_reuse.checked_step`: predictor, BDF2 step with the kept
factorisation, error norm), rejection and the PI step-size controller (:func:`error_factor`,
:func:`next_step`, which the Python loop of the other engines calls too), the predictor's
points, the scalar outputs of each accepted point when the segment records them and the
watched constraint margins. It returns to Python only at the segment's end, at a margin's
sign change (the event is located in Python, :func:`~battery_env.model.longstep._locate`),
when the output buffer is full, or on a failure that ends the segment, so a whole 1C
discharge costs one kernel call instead of one per internal step (the Python work per
internal step, unboxing some 70 kernel arguments, building the state and evaluating the
outputs in separate calls, was about as long as the step itself on chen2020).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .kernel import scalar_outputs
from .kernel_reuse import checked_step

#: :func:`run` return codes
DONE, EVENT, FULL, FAILED, TOO_SMALL, INTERNAL = range(6)
#: positions in ``ctl`` (floats): the next step length, the previous error, whether the last
#: attempt was rejected; and in ``cnt`` (ints): accepted and rejected steps, recorded rows,
#: the failed Newton's status and index
C_H, C_ERR_PREV, C_REJECTED = range(3)
N_STEPS, N_REJ, N_REC, F_STATUS, F_INDEX = range(5)
#: positions in a state record's scalars ``SF[row]``: time, dt_prev, has sens
R_T, R_DT, R_SENS = range(3)


@njit(cache=True, error_model="numpy")
def error_factor(t0, t1, t2, k, h):  # pragma: no cover - compiled
    """``(C_c / (C_c + C_p), order)`` of the local error estimate for the next step ``h``
    from the times of the last ``k`` (2 or 3) accepted points ``t0 < t1 < t2`` (``k = 2``:
    ``t1``, ``t2``); see :mod:`~battery_env.model.longstep`."""
    h1 = t2 - t1
    if k >= 3:
        h2 = t1 - t0
        omega = h / h1
        if omega <= 2.4:  # BDF2 is used (see DFN._bdf_step)
            a1 = (1 + omega) ** 2 / (1 + 2 * omega)
            a2 = omega**2 / (1 + 2 * omega)
            cc = (a2 * (h + h1) ** 3 - a1 * h**3) / 6.0
            cp = h * (h + h1) * (h + h1 + h2) / 6.0
            return cc / (cc + cp), 3
    # backward Euler error over a linear predictor (also a bound for BDF2's smaller error)
    return h / (2.0 * h + h1), 2


@njit(cache=True, error_model="numpy")
def next_step(h, err, err_prev, order, rejected, max_step, safety, grow, shrink, ki, kp):
    """The step after an accepted one of length ``h`` and error ``err`` (PI control,
    Gustafsson: ``h * safety err^(-ki/order) err_prev^(kp/order)`` between ``shrink h`` and
    ``grow h``, no growth right after a rejection, at most ``max_step``)."""  # noqa: D401
    scale = safety * err ** (-ki / order) * err_prev ** (kp / order)
    scale = min(1.0 if rejected else grow, max(shrink, scale))
    return min(h * scale, max_step)


@njit(cache=True, error_model="numpy")
def clamp(h, t, t_end):  # pragma: no cover - compiled
    """``(h, done)``: the step from ``t`` clamped to the end (the whole remainder, or half of
    it when ``h`` is more than half of it); ``done`` when nothing remains."""
    rem = t_end - t
    if rem <= 1e-9 * max(1.0, abs(t_end)):
        return h, True
    if h >= rem:
        h = rem
    elif h > 0.5 * rem:
        h = 0.5 * rem
    return h, False


@njit(cache=True, error_model="numpy")
def _push(tt, P, k, t, p):  # pragma: no cover - compiled
    """Append the point ``(t, p)`` to the last ``k`` (at most 3) points ``tt``/``P``, oldest
    first; returns the new count."""
    if k == 3:
        for i in range(2):
            tt[i] = tt[i + 1]
            P[i, :] = P[i + 1, :]
        k = 2
    tt[k] = t
    P[k, :] = p
    return k + 1


@njit(cache=True, error_model="numpy", nogil=True)
def run(
    I, t_end, rtol, max_step, thermal, tol, max_iter, project, keep, ikeep, meta, gam_tol,
    max_rate, far, m_ptr, m_idx, m_val, tx, X, tz, Z, npts, SX, SZ, SS, SF, ctl, cnt, y,
    rec, rec_on, ev_on, ev_rows, ev_signs, ev_limits, watch, ctl_c, kd, od, cond, iv0, iv1,
    v_scale,
):  # fmt: skip  # pragma: no cover - compiled
    """Internal steps at current ``I`` from the state record ``SX[0]``, ``SZ[0]``, ``SS[0]``,
    ``SF[0]`` (its BDF history: ``SX[1]``/``SZ[1]``, ``SF[0, R_DT]``) until ``t_end``.
    Records 1 and 2 are the two accepted points before record 0 (so record 1 is a whole
    state, its history in record 2).

    An accepted point's current sensitivity (``SS``, its ``SF[., R_SENS]`` flag) is
    computed on the segment's last step only (the step that reaches ``t_end``).

    ``tx``/``X`` (``npts[0]`` points) and ``tz``/``Z`` (``npts[1]``) are the predictor's
    accepted points, oldest first; an accepted point becomes record 0 (the former record 0
    record 1) and the newest predictor point. ``ctl``/``cnt`` carry the controller state
    and counts across calls (``C_*``, ``N_*``). With ``rec_on`` (or ``ev_on``) the scalar
    outputs of each accepted point go to ``rec[cnt[N_REC]]``; with ``ev_on`` the margins
    ``ev_signs (out[ev_rows] - ev_limits)`` of the constraints with ``watch`` set are
    checked (NaN: violated) and a constraint is watched from the first accepted point where
    it holds. ``ctl_c``: rtol is in ``rtol``; ``ctl_c`` = (safety, grow, shrink, ki, kp,
    min_step, v_floor), the voltage row checked on steps longer than ``v_floor`` only.
    ``iv0``, ``iv1``, ``v_scale``: the terminal voltage's row of the error norm
    (:func:`~battery_env.model.kernel_reuse.checked_step`; ``v_scale = rtol / vtol``, 0 for
    none). Returns a code: DONE, EVENT (the newest point violates a watched margin;
    record 1 is the last feasible point), FULL (``rec`` is full), FAILED (Newton failed at
    a step under ``min_step``: ``cnt[F_STATUS]``, ``cnt[F_INDEX]``, the value in ``ctl[3]``,
    the iterate in ``y``, its time in ``ctl[4]``), TOO_SMALL (the error test rejected a
    step under ``min_step``), INTERNAL (mismatched arrays).
    """
    safety, grow, shrink, ki, kp, min_step, v_floor = (
        ctl_c[0], ctl_c[1], ctl_c[2], ctl_c[3], ctl_c[4], ctl_c[5], ctl_c[6],
    )  # fmt: skip
    nx = SX.shape[1]
    # the current sensitivity only on a segment's last step (a state's sens is the guess of
    # a closed-loop step after a current change; the internal points never need one)
    sens_all = np.empty(y.size)
    no_sens = np.empty(0)
    xpred = np.empty(nx)
    out = np.empty(rec.shape[1])
    h = ctl[C_H]
    err_prev = ctl[C_ERR_PREV]
    rejected = ctl[C_REJECTED] > 0.0
    while True:
        t = SF[0, R_T]
        h, done = clamp(h, t, t_end)
        if done:
            ctl[C_H], ctl[C_ERR_PREV], ctl[C_REJECTED] = h, err_prev, 1.0 if rejected else 0.0
            return DONE
        t_new = t + h
        last = h >= t_end - t
        sens = sens_all if last else no_sens
        kx, kz = npts[0], npts[1]
        factor, order = error_factor(tx[0], tx[kx - 2], tx[kx - 1], kx, h)
        vs = v_scale if h > v_floor else 0.0
        st, idx, val, enorm = checked_step(
            tx, kx, X[0], X[1], X[2], tz, kz, Z[0], Z[1], Z[2], t_new, SX[0], SX[1],
            SF[0, R_DT], h, I, thermal, kd, tol, max_iter, project, keep, ikeep, meta,
            gam_tol, max_rate, far, m_ptr, m_idx, m_val, y, sens, xpred, cond, iv0, iv1, vs,
        )  # fmt: skip
        if st == 7:
            return INTERNAL
        if st != 0:
            cnt[N_REJ] += 1
            h *= 0.25
            if h < min_step:
                cnt[F_STATUS], cnt[F_INDEX] = st, idx
                ctl[3], ctl[4] = val, t_new
                ctl[C_H] = h
                return FAILED
            continue
        err = max(abs(factor) * enorm / rtol, 1e-10)
        if err > 1.0:
            cnt[N_REJ] += 1
            rejected = True
            h *= min(max(shrink, safety * err ** (-1.0 / order)), 0.9)
            if h < min_step:
                ctl[C_H] = h
                return TOO_SMALL
            continue
        h_next = next_step(
            h, err, err_prev, order, rejected, max_step, safety, grow, shrink, ki, kp
        )
        err_prev, rejected = err, False
        # accept: records 1 -> 2, 0 -> 1, the new point -> record 0
        for r in range(2, 0, -1):
            SX[r, :] = SX[r - 1, :]
            SZ[r, :] = SZ[r - 1, :]
            SS[r, :] = SS[r - 1, :]
            SF[r, :] = SF[r - 1, :]
        SX[0, :] = y[:nx]
        SZ[0, :] = y[nx:]
        if last:
            SS[0, :] = sens
        SF[0, R_T], SF[0, R_DT], SF[0, R_SENS] = t_new, h, 1.0 if last else 0.0
        cnt[N_STEPS] += 1
        npts[0] = _push(tx, X, kx, t_new, y[:nx])
        npts[1] = _push(tz, Z, kz, t_new, y[nx:])
        h = h_next
        if rec_on or ev_on:
            scalar_outputs(SX[0], SZ[0], I, t_new, od, out)
            rec[cnt[N_REC], :] = out
            cnt[N_REC] += 1
            if ev_on:
                g = np.inf
                for q in range(ev_rows.size):
                    m = ev_signs[q] * (out[ev_rows[q]] - ev_limits[q])
                    if m != m:
                        m = -np.inf
                    if watch[q] and m < g:
                        g = m
                if g < 0.0:
                    ctl[C_H], ctl[C_ERR_PREV], ctl[C_REJECTED] = h, err_prev, 0.0
                    return EVENT
                for q in range(ev_rows.size):
                    m = ev_signs[q] * (out[ev_rows[q]] - ev_limits[q])
                    if m >= 0.0:
                        watch[q] = True
            if cnt[N_REC] == rec.shape[0]:
                ctl[C_H], ctl[C_ERR_PREV], ctl[C_REJECTED] = h, err_prev, 0.0
                return FULL
