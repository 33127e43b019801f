"""Straightforward NumPy implementations of vjax's hot paths: the baselines of the benchmarks and an
independent cross-check in the tests. Written from the papers' equations, not from vjax's code."""

from __future__ import annotations

import numpy as np


def tsk_output_numpy(centres, widths, outputs, table, num_sets, x):
    """Zero-order TSK (eq. 2 of Ahmadzadeh et al. 2013) by explicit product over the rule grid.

    centres / widths: lists of (N_i,) arrays; outputs (K,); table: rule -> output index (row-major over
    num_sets); x (N, n). Returns (N,).
    """
    n = x.shape[0]
    strengths = np.ones((n, 1))
    for i, (c, s) in enumerate(zip(centres, widths)):
        z = np.exp(-(((x[:, i:i + 1] - c[None, :]) / s[None, :]) ** 2))  # (N, N_i)
        strengths = (strengths[:, :, None] * z[:, None, :]).reshape(n, -1)
    y = np.asarray(outputs)[np.asarray(table)]
    return strengths @ y / strengths.sum(axis=1)


def split_theta(theta, num_sets):
    """Inverse of vjax.fuzzy.to_vector for one vector: centres, widths (exp of log), outputs."""
    offsets = np.cumsum([0, *num_sets, *num_sets])
    k = len(num_sets)
    centres = [theta[offsets[i]:offsets[i + 1]] for i in range(k)]
    widths = [np.exp(theta[offsets[k + i]:offsets[k + i + 1]]) for i in range(k)]
    return centres, widths, theta[offsets[-1]:]


def tuning_objective_numpy(thetas, inputs, targets, num_sets, table):
    """J = 1/2 sum (f - y)^2 for each row of thetas (P, D): a plain loop over the population."""
    values = np.empty(thetas.shape[0])
    for p, theta in enumerate(thetas):
        centres, widths, outputs = split_theta(theta, num_sets)
        residual = tsk_output_numpy(centres, widths, outputs, table, num_sets, inputs) - targets
        values[p] = 0.5 * np.sum(residual**2)
    return values


def dmp_time_weights_numpy(t, centres, width):
    """h_i(t) of eq. 1 (Carrera et al. 2014) for times t (N,) -> (N, K)."""
    logits = -0.5 * ((t[:, None] - centres[None, :]) / width) ** 2
    logits -= logits.max(axis=1, keepdims=True)
    w = np.exp(logits)
    return w / w.sum(axis=1, keepdims=True)


def dmp_fit_numpy(times, positions, velocities, accelerations, num_gaussians, kp_min, kp_max, consistent=True):
    """The extended-DMP fit (Carrera et al. 2014 eq. 1-7, plus the consistent re-estimation), written
    with plain NumPy loops: lists of (T_m,) times and (T_m, D) arrays (already time-aligned: every
    demonstration spans [0, t_final] after rescaling). Returns (centres, width, attractors, stiffness,
    kv, alpha, t_final)."""
    durations = np.array([t[-1] - t[0] for t in times])
    t_final = durations.mean()
    t_all, x_all, v_all, a_all = [], [], [], []
    for t, x, v, a, d in zip(times, positions, velocities, accelerations, durations):
        f = d / t_final
        t_all.append((t - t[0]) / f)
        x_all.append(x)
        v_all.append(v * f)
        a_all.append(a * f * f)
    t, x, xd, xdd = (np.concatenate(z) for z in (t_all, x_all, v_all, a_all))
    k = num_gaussians
    centres = np.linspace(0.0, t_final, k) if k > 1 else np.array([0.5 * t_final])
    width = t_final / k
    h = dmp_time_weights_numpy(t, centres, width)
    kp = 0.5 * (kp_min + kp_max)
    kv = 2 * np.sqrt(kp)
    y = xdd / kp + xd * kv / kp + x
    mu = np.linalg.lstsq(h, y, rcond=None)[0]
    dims = x.shape[1]
    inverse_eigs, vectors = [], []
    for i in range(k):
        r = h[:, i:i + 1] * (y - mu[i])
        cov = np.cov(r.T, bias=True).reshape(dims, dims)
        cov += 1e-6 * np.trace(cov) / dims * np.eye(dims)
        lam, vec = np.linalg.eigh(np.linalg.inv(cov))
        inverse_eigs.append(lam)
        vectors.append(vec)
    lo = min(l.min() for l in inverse_eigs)
    hi = max(l.max() for l in inverse_eigs)
    stiffness = np.array([vec @ np.diag(kp_min + (kp_max - kp_min) * (lam - lo) / (hi - lo)) @ vec.T
                          for lam, vec in zip(inverse_eigs, vectors)])
    if consistent:
        rows, rhs = [], []
        for j in range(len(t)):
            kp_t = np.einsum("k,kde->de", h[j], stiffness)
            rows.append(np.concatenate([h[j, i] * stiffness[i] for i in range(k)], axis=1))
            rhs.append(xdd[j] + kv * xd[j] + kp_t @ x[j])
        mu = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)[0].reshape(k, dims)
    alpha = -np.log(0.01) / t_final
    return centres, width, mu, stiffness, kv, alpha, t_final


def dmp_rollout_numpy(centres, width, attractors, stiffness, damping, alpha, t_final, starts, num_steps, dt):
    """Reproduce eq. 8-10 for a batch of starts (B, D) with a Python loop over time steps (semi-implicit
    Euler, exact phase clock, decision 1); damping (K, D, D). Returns positions (num_steps, B, D)."""
    x = np.array(starts, dtype=float)
    v = np.zeros_like(x)
    s = 1.0
    s_final = np.exp(-alpha * t_final)
    out = np.empty((num_steps,) + x.shape)
    for n in range(num_steps):
        t = -np.log(s) / alpha
        h = dmp_time_weights_numpy(np.array([t]), centres, width)[0]
        kp_t = np.einsum("k,kde->de", h, stiffness)
        kv_t = np.einsum("k,kde->de", h, damping)
        pull = np.einsum("k,kde,ke->d", h, stiffness, attractors)
        acc = pull[None] - x @ kp_t.T - v @ kv_t.T
        v = v + dt * acc
        x = x + dt * v
        s = max(s * np.exp(-alpha * dt), s_final)
        out[n] = x
    return out


def _skew_np(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fossen_derivative_numpy(p, eta, nu, thrust, command, health, current_ned=None):
    """Eq. 6 of the persistent-autonomy chapter for one vehicle, written directly from Fossen (2011);
    ``p`` is a dict of NumPy arrays (mass, inertia, cog, cob, buoyancy, added_mass, linear, quadratic,
    configuration, tmin, tmax, tau). Returns (eta_dot, nu_dot, thrust_dot).

    ``thrust`` is the thrusters' lag state; health scales its output (the delivered force is
    health * thrust). ``current_ned`` (3,): an ocean current constant in NED [m/s], in Fossen's
    relative-motion form (2011, §10.3, eq. 10.1-10.3): M_RB nu' + M_A nu_r' + C_RB(nu) nu + C_A(nu_r) nu_r
    + D(nu_r) nu_r + g = tau, nu_r = nu - nu_c, nu_c = [R^T v_c; 0]. Solved here for nu_r' (then
    nu' = nu_r' + nu_c'), with nu_c' = [(dR/dt)^T v_c; 0] and dR/dt = R S(omega) (Fossen 2011, ch. 2)."""
    m, rg, rb = p["mass"], p["cog"], p["cob"]
    s = _skew_np(m * rg)
    m_rb = np.block([[m * np.eye(3), -s], [s, p["inertia"] - m * _skew_np(rg) @ _skew_np(rg)]])
    mass = m_rb + p["added_mass"]

    def coriolis(mm, v):
        a = mm[:3, :3] @ v[:3] + mm[:3, 3:] @ v[3:]
        b = mm[3:, :3] @ v[:3] + mm[3:, 3:] @ v[3:]
        return np.block([[np.zeros((3, 3)), -_skew_np(a)], [-_skew_np(a), -_skew_np(b)]])

    phi, theta, psi = eta[3:]
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    r = np.array([[cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
                  [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
                  [-st, ct * sf, ct * cf]])
    t = np.array([[1, sf * np.tan(theta), cf * np.tan(theta)], [0, cf, -sf], [0, sf / ct, cf / ct]])
    w, b = 9.81 * m, p["buoyancy"]
    g = np.array([(w - b) * st, -(w - b) * ct * sf, -(w - b) * ct * cf,
                  -(rg[1] * w - rb[1] * b) * ct * cf + (rg[2] * w - rb[2] * b) * ct * sf,
                  (rg[2] * w - rb[2] * b) * st + (rg[0] * w - rb[0] * b) * ct * cf,
                  -(rg[0] * w - rb[0] * b) * ct * sf - (rg[1] * w - rb[1] * b) * st])
    current = np.zeros(3) if current_ned is None else np.asarray(current_ned, dtype=float)
    nu_c = np.concatenate([r.T @ current, np.zeros(3)])
    nu_c_dot = np.concatenate([(r @ _skew_np(nu[3:])).T @ current, np.zeros(3)])
    nu_r = nu - nu_c
    damping = np.diag(p["linear"] + p["quadratic"] * np.abs(nu_r))
    force = p["configuration"] @ (health * thrust)
    nu_r_dot = np.linalg.solve(mass, force - coriolis(m_rb, nu) @ nu - coriolis(p["added_mass"], nu_r) @ nu_r
                               - damping @ nu_r - g - m_rb @ nu_c_dot)
    nu_dot = nu_r_dot + nu_c_dot
    eta_dot = np.concatenate([r @ nu[:3], t @ nu[3:]])
    return eta_dot, nu_dot, (np.clip(command, p["tmin"], p["tmax"]) - thrust) / p["tau"]


def fossen_step_numpy(p, eta, nu, thrust, command, health, dt, method="semi_implicit_euler", current_ned=None):
    """One step for one vehicle (RK4, or semi-implicit Euler with the exact lag)."""
    if method == "rk4":
        def f(e, v, th):
            return fossen_derivative_numpy(p, e, v, th, command, health, current_ned)
        k1 = f(eta, nu, thrust)
        k2 = f(*(x + dt / 2 * k for x, k in zip((eta, nu, thrust), k1)))
        k3 = f(*(x + dt / 2 * k for x, k in zip((eta, nu, thrust), k2)))
        k4 = f(*(x + dt * k for x, k in zip((eta, nu, thrust), k3)))
        return tuple(x + dt / 6 * (a + 2 * b_ + 2 * c + d) for x, a, b_, c, d in zip((eta, nu, thrust), k1, k2, k3, k4))
    _, nu_dot, _ = fossen_derivative_numpy(p, eta, nu, thrust, command, health, current_ned)
    nu = nu + dt * nu_dot
    eta_dot, _, _ = fossen_derivative_numpy(p, eta, nu, thrust, command, health, current_ned)
    eta = eta + dt * eta_dot
    thrust = thrust + (1 - np.exp(-dt / p["tau"])) * (np.clip(command, p["tmin"], p["tmax"]) - thrust)
    return eta, nu, thrust


def numpy_vehicle_params(params):
    """The NumPy dict of a vjax VehicleParams."""
    a = lambda x: np.asarray(x, dtype=float)  # noqa: E731
    return dict(mass=float(params.mass_kg), inertia=a(params.inertia_kgm2), cog=a(params.cog_m), cob=a(params.cob_m),
                buoyancy=float(params.buoyancy_n), added_mass=a(params.added_mass), linear=a(params.linear_damping),
                quadratic=a(params.quadratic_damping), configuration=a(params.configuration),
                tmin=a(params.thrust_min_n), tmax=a(params.thrust_max_n), tau=float(params.thruster_time_constant_s))
