/* hertz_mindlin.h: the Hertz-Mindlin (no-slip) contact law with viscous damping, as in MODEL.md
 * (Ma et al., Acta Phys. Sin. 67, 044501 (2018); the damping is that of Tsuji et al. 1992 in the
 * sqrt(5/6) form used by LIGGGHTS and EDEM).
 *
 * One function for every contact, grain-grain or grain-wall (a wall is a sphere of infinite radius
 * and mass: R* = R_i, m* = m_i, and its normal does not turn as the grain slides, so the rotation
 * term of du_t/dt vanishes: inv_dist = 0). It is written so that swapping i and j gives exactly the
 * opposite force and tangential displacement in floating point: every input is either symmetric
 * (delta, R*, m*, the sums a_i w_i + a_j w_j) or exactly antisymmetric (n, v_ij, u_t).
 *
 * One small function per term, each a section of docs/model.md and each the twin of the function of the
 * same name and parameters in pyclog/core/law.py (the float64 reference, where the terms are
 * registered): hertz_normal (the normal force), viscous_damping (the damping of a spring, normal and
 * tangential), mindlin_stiffness, tangential_history (the tangential spring's update, chosen by
 * numerics.tangential_spring: PYCLOG_SPRING_INCREMENTAL, PYCLOG_SPRING_RESCALED) and mindlin_tangential (the
 * tangential force and Coulomb, docs/model-sliding.md), saturated_shear, rolling_resistance (an added term: called at each
 * contact by rolling_resistance_at, through the call-site macros the prelude defines for the added terms compiled in,
 * pyclog.core.law.kernel_prelude), and, beside the law, contact_stability (the observer of
 * "Time step and the stability checks": whether the step still follows the contact). hertz_mindlin()
 * is the law: the terms together.
 */

/* ---- the damping of a spring: gamma = -2 sqrt(5/6) beta sqrt(k m*), from k m* (kg N/m) ---- */
INLINE real viscous_damping(real beta, real stiffness_mass) {
    return (real)(-2.0 * SQRT_5_6) * beta * sqrt(stiffness_mass);
}

/* ---- k_t = 8 G* sqrt(R* delta), N/m ---- */
INLINE real mindlin_stiffness(real shear_eff, real sqrt_Rd) { return (real)8 * shear_eff * sqrt_Rd; }

/* ---- the normal part: F_n = k_n delta - gamma_n v_n along n, k_n = 4/3 Y* sqrt(R* delta) ---- */
typedef struct {
    real f_n;      /* signed normal force along n on grain i, N (clamped at 0 unless PYCLOG_ATTRACTIVE) */
    real k_n;      /* normal stiffness 4/3 Y* sqrt(R* delta), N/m */
    real gamma_n;  /* normal damping coefficient -2 sqrt(5/6) beta sqrt(2 Y* m* sqrt(R* delta)), kg/s (0 undamped) */
    real sqrt_Rd;  /* sqrt(R* delta), m: the tangential stiffness shares it */
} NormalForce;

/* delta: overlap (> 0), m; v_n = v_ij . n, m/s; pair = (Y*, G*, beta, mu) */
INLINE NormalForce hertz_normal(real delta, real radius_eff, real mass_eff, real v_n, real4 pair) {
    NormalForce out;
    const real young_eff = pair.x, beta = pair.z;
    out.sqrt_Rd = sqrt(radius_eff * delta);
    out.k_n = (real)(4.0 / 3.0) * young_eff * out.sqrt_Rd;
    real f_n = out.k_n * delta;
#if PYCLOG_DAMPING
    /* on the normal spring's own stiffness dF_n/d delta = 2 Y* sqrt(R* delta) */
    const real gamma_n = viscous_damping(beta, (real)2 * young_eff * mass_eff * out.sqrt_Rd);
    f_n -= gamma_n * v_n;
    out.gamma_n = gamma_n;
#else
    out.gamma_n = (real)0;
#endif
#if !PYCLOG_ATTRACTIVE
    f_n = fmax(f_n, (real)0);
#endif
    out.f_n = f_n;
    return out;
}

/* ---- F_e + s F_d with |F_e + s F_d| = f_t_max, 0 <= s < 1: a sticking contact's viscous shear F_d
 * saturating so that spring (|F_e| <= f_t_max) and shear stay within the Coulomb limit ---- */
INLINE real4 saturated_shear(real4 f_e, real4 f_d, real f_t_max) {
    /* in units of mu |F_n| (> 0 here): a, b, c of order 1, so float32 neither underflows nor
     * overflows for the tiny forces of a barely touching pair */
    const real inv_max = (real)1 / f_t_max;
    const real4 e = f_e * inv_max, d = f_d * inv_max;
    const real a = dot3(d, d), b = (real)2 * dot3(e, d), c = dot3(e, e) - (real)1;
    const real root = sqrt(fmax(b * b - (real)4 * a * c, (real)0));
    /* the root in [0, 1) of a s^2 + b s + c = 0 (c <= 0), in the form that does not cancel;
     * clamped (fmax also maps a NaN to 0): rounding can put c slightly above 0 or a at 0 */
    const real s = fmin(fmax(b < (real)0 ? (root - b) / ((real)2 * a)
                                         : (b + root > (real)0 ? -(real)2 * c / (b + root) : (real)0),
                             (real)0), (real)1);
    return f_e + s * f_d;
}

/* ---- the tangential spring's update (numerics.tangential_spring, docs/model.md "The tangential spring"):
 * the history h a contact keeps (xyz; its w is the Coulomb mode and the stuck count, kept_shear) is
 *   total (default)                         u_t, m:  u_t <- u_t + dt (v_t - (u_t . v_ij) n / |r_ij|), F_e = -k_t u_t
 *   incremental (PYCLOG_SPRING_INCREMENTAL)  F_e, N:  F_e <- turned(F_e) - k_t v_t dt (YADE's Mindlin law)
 *   rescaled (and PYCLOG_SPRING_RESCALED)    F_e, N:  as incremental, but while the overlap falls (v_n > 0) the
 *                                            turned force first scales as k_t does, by k_t(delta) / k_t(delta_prev)
 *                                            = sqrt(delta / (delta + v_n dt)) (Thornton, Cummins & Cleary 2011)
 * Every history turns with the contact plane by the same rotation term and is kept in it. ---- */
INLINE real4 tangential_history(real4 h_old, real4 n, real4 v_t, real4 v_ij, real v_n, real delta, real inv_dist,
                                real k_t, real dt_shear) {
#if !PYCLOG_SPRING_INCREMENTAL
    /* du_t/dt = v_t - (u_t . v_ij) r_ij / |r_ij|^2, then kept exactly in the current contact plane */
    real4 u = h_old + dt_shear * (v_t - (dot3(h_old, v_ij) * inv_dist) * n);
    u.w = (real)0;
    u -= dot3(u, n) * n;
    return u;
#else
    real4 h = h_old - (dt_shear * dot3(h_old, v_ij) * inv_dist) * n;
    h.w = (real)0;
    h -= dot3(h, n) * n;
#if PYCLOG_SPRING_RESCALED
    if (v_n > (real)0) h *= sqrt(delta / (delta + dt_shear * v_n)); /* unloading: k_t(delta) / k_t(delta_prev) */
#endif
    return h - (k_t * dt_shear) * v_t;
#endif
}

/* the spring force F_e (N) that a history h holds, and the history that holds a spring force f_e */
INLINE real4 spring_of_history(real4 h, real k_t) {
#if !PYCLOG_SPRING_INCREMENTAL
    return -k_t * h;
#else
    return h;
#endif
}
INLINE real4 history_of_spring(real4 f_e, real k_t) {
#if !PYCLOG_SPRING_INCREMENTAL
    /* k_t = 0 when the overlap rounds to 0 (float32 positions of a pair barely touching) */
    return k_t > (real)0 ? -f_e / k_t : (real4)(0);
#else
    return f_e;
#endif
}

/* ---- the tangential part: the Mindlin spring with damping, capped by Coulomb ---- */
typedef struct {
    real4 force;  /* F_t on grain i, N */
    real4 shear;  /* the spring's new history (tangential_history: u_t in m, or F_e in N); its w: the SHEAR_* mode */
    real k_t;     /* tangential stiffness 8 G* sqrt(R* delta), N/m */
    int loaded;   /* the integrated spring carries a displacement (not a head-on contact) */
} TangentialForce;

/* n: unit normal pointing from the partner to grain i; f_n, sqrt_Rd: from hertz_normal; delta: the overlap, m;
 * v_ij: v_i - v_j; v_n = v_ij . n; spin: a_i w_i + a_j w_j (rad m/s) with a_i the distance from the centre of i
 * to the contact point; inv_dist = 1/|r_ij| (0 for a wall); pair = (Y*, G*, beta, mu); u_old: the spring's
 * history carried from the previous step (xyz); dt_shear: the step that advances it. */
INLINE TangentialForce mindlin_tangential(real4 n, real f_n, real delta, real sqrt_Rd, real mass_eff, real4 v_ij,
                                          real v_n, real4 spin, real inv_dist, real4 pair, real4 u_old,
                                          real dt_shear) {
    TangentialForce out;
    const real shear_eff = pair.y, beta = pair.z, mu = pair.w;
    /* tangential relative velocity at the contact point: v_t = v_ij - v_n n - (a_i w_i + a_j w_j) x n */
    const real4 v_t = v_ij - v_n * n - cross3(spin, n);
    /* k_t = 8 G* sqrt(R* delta) */
    const real k_t = mindlin_stiffness(shear_eff, sqrt_Rd);
    real4 u = tangential_history(u_old, n, v_t, v_ij, v_n, delta, inv_dist, k_t, dt_shear);
    out.loaded = dot3(u, u) > (real)0;
    out.k_t = k_t;
    /* F_t = F_e - gamma_t v_t: opposes displacement and sliding */
    const real4 f_e = spring_of_history(u, k_t); /* the elastic spring alone */
#if PYCLOG_DAMPING
    const real gamma_t = viscous_damping(beta, k_t * mass_eff);
    real4 f_t = f_e - gamma_t * v_t;
#else
    real4 f_t = f_e;
#endif
    const real f_t_max = mu * fabs(f_n);
    real mode = (real)SHEAR_STICKS;
    /* Coulomb (docs/model-sliding.md): the contact slides when its elastic spring alone exceeds
     * mu |F_n|. A sliding contact carries no viscous shear: its force is the spring capped at mu |F_n|
     * along the spring's own direction, and the spring is set to agree with it (u_t = -F_t / k_t, or
     * F_e = F_t), so that it never winds against the slip. The slip (the displacement the spring does
     * not take) runs against F_t: friction never does positive work on it. */
    const real f_e_len = sqrt(dot3(f_e, f_e));
    if (f_e_len > f_t_max || f_t_max <= (real)0) {
        f_t = f_e_len > (real)0 ? f_e * (f_t_max / f_e_len) : (real4)(0);
        u = history_of_spring(f_t, k_t);
        mode = (real)SHEAR_SLIDES;
    }
#if !PYCLOG_SLIDING_YADE
    else if (dot3(f_t, f_t) > f_t_max * f_t_max) {
        /* a sticking contact whose viscous shear would carry it past mu |F_n| (YADE lets it): the
         * viscous part saturates, F_t = F_e + s F_d with |F_t| = mu |F_n| and 0 <= s < 1. The spring's
         * own force is passed on whole, so the contact never gives back more than its spring stored */
        f_t = saturated_shear(f_e, f_t - f_e, f_t_max);
    }
#endif
    out.force = f_t;
    out.shear = u;
    out.shear.w = mode;
    return out;
}

/* ---- the law: one contact's force, torque and new u_t ---- */
typedef struct {
    real4 force;   /* on grain i, N */
    real4 torque;  /* on grain i about its centre, N m */
    real4 shear;   /* the spring's updated history (u_t, m, or F_e, N); its w: the SHEAR_* mode (contact_stability adds
                    * 4 x the steps stuck above the omega dt limit) */
    real f_n;                /* the signed normal force along n, N (handed on to the added terms: ContactSite) */
    real k_n, gamma_n, k_t;  /* the contact's stiffnesses (N/m) and normal damping (kg/s), for the observer */
    int loaded;              /* the tangential spring is loaded (see TangentialForce) */
} ContactResult;

/* lever_i = a_i; the other arguments as for hertz_normal and mindlin_tangential */
INLINE ContactResult hertz_mindlin(real4 n, real delta, real radius_eff, real mass_eff,
                                   real4 v_ij, real4 spin, real lever_i, real inv_dist,
                                   real4 pair, real4 u_old, real dt_shear) {
    ContactResult out;
    const real v_n = dot3(v_ij, n);
    const NormalForce normal = hertz_normal(delta, radius_eff, mass_eff, v_n, pair);
    out.force = normal.f_n * n;
    out.f_n = normal.f_n;
    out.torque = (real4)(0);
    out.shear = (real4)(0);
    out.k_n = normal.k_n;
    out.gamma_n = normal.gamma_n;
    out.k_t = (real)0;
    out.loaded = 0;
#if PYCLOG_FRICTION
    const TangentialForce tangential = mindlin_tangential(n, normal.f_n, delta, normal.sqrt_Rd, mass_eff, v_ij, v_n,
                                                          spin, inv_dist, pair, u_old, dt_shear);
    out.force += tangential.force;
    /* torque about the centre of i: (-a_i n) x F_t */
    out.torque = lever_i * cross3(tangential.force, n);
    out.shear = tangential.shear;
    out.k_t = tangential.k_t;
    out.loaded = tangential.loaded;
#endif
    return out;
}

/* ---- what a contact's call site hands to an added term (pyclog.core.law.ContactSite; the terms compiled in
 * are called by the macros of pyclog.core.law.kernel_prelude): the contact as hertz_mindlin saw it ---- */
typedef struct {
    real4 n;          /* unit normal from the partner to i */
    real delta;       /* overlap, m */
    real radius_eff;  /* R* (R_i for a wall), m */
    real f_n;         /* the signed normal force along n (ContactResult.f_n), N */
    real4 omega_rel;  /* w_i - w_j (w_i for a wall), rad/s */
    real4 pair;       /* (Y*, G*, beta, mu) */
    real dt_shear;    /* the step that advances the histories, s */
} ContactSite;

/* what an added term gives back: its torque on i (the partner feels the opposite) and its new history */
typedef struct {
    real4 torque;   /* N m */
    real4 history;  /* the term's real4 of history, kept after u_t */
} TermResult;

INLINE ContactSite contact_site(real4 n, real delta, real radius_eff, real f_n, real4 omega_rel, real4 pair,
                                real dt_shear) {
    ContactSite s;
    s.n = n;
    s.delta = delta;
    s.radius_eff = radius_eff;
    s.f_n = f_n;
    s.omega_rel = omega_rel;
    s.pair = pair;
    s.dt_shear = dt_shear;
    return s;
}

/* ---- rolling resistance: an elastic-plastic spring on the relative rolling (Ai et al. 2011, model C
 * without its dashpot; the rolling stiffness of Iwashita & Oda 1998) ---- */
typedef struct {
    real4 torque;  /* on grain i about its centre, N m (the partner feels the opposite) */
    real4 spring;  /* the new spring torque M_r, N m, kept as the contact's rolling history */
} RollingTorque;

/* n, delta, radius_eff, pair: as for hertz_mindlin; f_n: its normal force; omega_rel = w_i - w_j (w_i for a
 * wall), rad/s; mu_r: the rolling friction coefficient; m_old: the spring torque of the previous step;
 * dt_shear: the step that advances it. The spring winds with the rolling part of the relative rotation,
 * M_r <- M_r - k_r w_r dt, k_r = k_t R*^2, is kept in the contact plane as the normal turns, and is capped
 * at full mobilisation, |M_r| <= mu_r R* |F_n| (the cap of Coulomb's law, for torques) */
INLINE RollingTorque rolling_resistance(real4 n, real delta, real f_n, real radius_eff, real4 omega_rel, real4 pair,
                                        real mu_r, real4 m_old, real dt_shear) {
    RollingTorque out;
    const real4 w_r = omega_rel - dot3(omega_rel, n) * n; /* torsion about n is not rolling */
    const real k_r = mindlin_stiffness(pair.y, sqrt(radius_eff * delta)) * radius_eff * radius_eff;
    real4 m = m_old - (k_r * dt_shear) * w_r;
    m.w = (real)0;
    m -= dot3(m, n) * n;
    const real m_max = mu_r * radius_eff * fabs(f_n);
    const real m_len = sqrt(dot3(m, m));
    if (m_len > m_max) m = m_len > (real)0 ? m * (m_max / m_len) : (real4)(0);
    out.torque = m;
    out.spring = m;
    return out;
}

/* rolling_resistance at a contact's call site (forces.cl, through PAIR_TERMS and WALL_TERMS): its torque on i
 * and its new history; pair: its columns (mu_r, 0, 0, 0); history: its spring torque M_r of the step before */
INLINE TermResult rolling_resistance_at(const ContactSite site, __global const real4 *pair, const real4 history) {
    const RollingTorque roll = rolling_resistance(site.n, site.delta, site.f_n, site.radius_eff, site.omega_rel,
                                                  site.pair, pair[0].x, history, site.dt_shear);
    TermResult out;
    out.torque = roll.torque;
    out.history = roll.spring;
    return out;
}

/* ---- the stability observer, beside the law: can the step follow this contact? ---- */
typedef struct {
    real damping_rate; /* gamma_n / m*, 1/s: the step must stay well below its inverse */
    real omega2;       /* squared angular frequency of the contact's fastest mode, k / m_eff, 1/s^2:
                        * the normal spring always, the tangential one once it has been loaded above
                        * the limit for STUCK_STEPS steps in a row */
    real stuck;        /* the steps in a row the loaded tangential spring has been above the limit */
} ContactStability;

/* c: the law's result for this contact; u_old: the u_t it started from, whose w holds the previous
 * step's count (4 x stuck + mode); omega2_limit: (max_omega_dt / dt)^2 */
INLINE ContactStability contact_stability(const ContactResult c, real mass_eff, real4 u_old, real omega2_limit) {
    ContactStability out;
#if PYCLOG_DAMPING
    out.damping_rate = c.gamma_n / mass_eff;
#else
    out.damping_rate = (real)0;
#endif
    /* normal mode: dF_n/d delta = 2 Y* sqrt(R* delta) = 3/2 k_n on m* */
    out.omega2 = (real)1.5 * c.k_n / mass_eff;
    out.stuck = (real)0;
#if PYCLOG_FRICTION
    /* tangential mode, counted while the spring is loaded (an unloaded one is not integrated: head-on
     * impacts): the contact point of two spheres (I = 2/5 m R^2) answers a tangential force with
     * 1/m* + 5/2 (1/m_i + 1/m_j) = 7/2 / m*, so its spring acts on 2/7 m*. Sliding does not reset the
     * count: an unstable sticking spring grows until Coulomb caps it, then sticks again */
    const real omega2_t = (real)3.5 * c.k_t / mass_eff;
    out.stuck = (c.loaded && omega2_t > omega2_limit) ? floor(u_old.w * (real)0.25) + (real)1 : (real)0;
    if (out.stuck > (real)STUCK_STEPS) out.omega2 = fmax(out.omega2, omega2_t);
#endif
    return out;
}

/* the u_t a contact keeps: the law's, with the observer's count packed into w (4 x stuck + mode) */
INLINE real4 kept_shear(const ContactResult c, const ContactStability s) {
    real4 u = c.shear;
#if PYCLOG_FRICTION
    u.w = (real)4 * s.stuck + c.shear.w;
#endif
    return u;
}
