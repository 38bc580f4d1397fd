"""The same arm in another engine: a MuJoCo model of the bar chain, and its comparison with the plant FMU.

MuJoCo (``pip install mujoco``) integrates its own multibody dynamics; nothing of ``fmu_src`` is
used. The mapping (contract model, paper discretization):

* link ``i``: a body ``hub_i`` on a hinge ``theta_i`` (about z, at joint ``i``) carrying the hub's
  mass and inertia ``J_hub[i]`` and the link's root point mass ``m_link/(2N)``; then ``N`` bodies
  ``bar_i_j``, each on a hinge ``phi_ij`` at its near end with stiffness ``b`` and damping ``c``
  (the spring and its Rayleigh damper), carrying the point mass at its far end (``m_link/N``
  inside, ``m_link/(2N)`` at the tip);
* the next hub is a child of the last bar at its far end (the stator rigid with the last bar,
  eq. 4), and the payload's mass and inertia ride on the last bar of the last link;
* ``second-order``: the root spring is ``2 b`` with the damping ``2 c``; the tip frame that turns with the extrapolated
  slope has no rigid body in MuJoCo, so the mapping is exact only without a body at the tip that
  turns with it: one link and ``J_payload = 0`` (:func:`exact_mapping`);
* inputs: ``tau[i]`` and ``M[i,j]`` as generalized forces on their hinges, the tip force on the
  last bar's point mass, all held over each communication step; gravity along -Y0; no joint
  friction (``k_f = 0`` in the FMU), no contacts.

MuJoCo's springs are linear (torque ``-b phi``) where the model's are ``-b sin(phi)``: for
``|phi| <= 1e-3`` rad the two differ by less than 2e-7 relatively, so trajectories in that regime
compare to far better than 1e-4. Point masses get a rotational inertia of 1e-14 kg m^2, which
MuJoCo needs and which changes nothing at that level.
"""
from __future__ import annotations

import numpy as np

POINT_INERTIA = 1e-14  # kg m^2


def exact_mapping(n_links: int, discretization: str, J_payload: float) -> bool:
    """Whether the MuJoCo chain is the same model (see the module docstring)."""
    return discretization == "paper" or (n_links == 1 and J_payload == 0.0)


def mjcf(n_links: int, n_segments: int, discretization: str = "paper", L=0.5, EI=6.6667, m_link=0.3924,
         c=0.15, m_hub=1.0, J_hub=0.1, m_payload=0.1, J_payload=0.005, gravity=0.0, timestep=1e-5,
         integrator="RK4") -> str:
    """The MJCF text of the arm (per-link values may be given as sequences)."""
    if not exact_mapping(n_links, discretization, J_payload):
        raise ValueError(f"no exact MuJoCo model of {n_links} links, {discretization}, J_payload = {J_payload}")
    per = lambda x: np.broadcast_to(np.asarray(x, float), (n_links,))  # noqa: E731
    L, EI, m_link, c, m_hub, J_hub = map(per, (L, EI, m_link, c, m_hub, J_hub))
    N = n_segments
    eps = POINT_INERTIA

    def inertia(j):
        j = max(float(j), eps)
        return f'{j!r} {j!r} {j!r}'

    def num(x):
        return repr(float(x))

    out = [f'<mujoco model="flexarm_{n_links}x{N}"><compiler angle="radian" autolimits="true"/>',
           f'<option timestep="{num(timestep)}" integrator="{integrator}" gravity="0 {num(-gravity)} 0">'
           '<flag contact="disable"/></option><worldbody>']
    closing = []
    for i in range(n_links):
        eta = L[i] / N
        b = EI[i] / eta
        pos = "0 0 0" if i == 0 else f"{num(L[i - 1] / N)} 0 0"
        out.append(f'<body name="hub_{i + 1}" pos="{pos}"><joint name="theta_{i + 1}" type="hinge" axis="0 0 1"/>'
                   f'<inertial pos="0 0 0" mass="{num(m_hub[i] + m_link[i] / (2 * N))}" diaginertia="{inertia(J_hub[i])}"/>')
        closing.append("</body>")
        for j in range(N):
            root = 2.0 if (j == 0 and discretization == "second-order") else 1.0
            k = root * b
            mass = m_link[i] / N if j < N - 1 else m_link[i] / (2 * N)
            J = 0.0
            if i == n_links - 1 and j == N - 1:
                mass += m_payload
                J = J_payload
            bpos = "0 0 0" if j == 0 else f"{num(eta)} 0 0"
            out.append(f'<body name="bar_{i + 1}_{j + 1}" pos="{bpos}">'
                       f'<joint name="phi_{i + 1}_{j + 1}" type="hinge" axis="0 0 1" stiffness="{num(k)}" damping="{num(root * c[i])}"/>'
                       f'<inertial pos="{num(eta)} 0 0" mass="{num(mass)}" diaginertia="{inertia(J)}"/>')
            closing.append("</body>")
    out += closing[::-1]
    out.append("</worldbody></mujoco>")
    return "".join(out)


def simulate(xml: str, n_links: int, n_segments: int, theta0, phi0, stop_time: float, step: float,
             inputs=None) -> dict:
    """Run the MuJoCo model from rest at ``(theta0, phi0)`` to ``stop_time``; inputs (a function of
    the step's start time returning ``{"tau": (n,), "M": (n, N), "F_tip": (2,)}``) held over each
    communication ``step``. Returns ``{"time", "theta" (k, n), "phi" (k, n, N), "dtheta", "dphi",
    "warnings"}`` at every communication point."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    N = n_segments
    idx_theta = [model.joint(f"theta_{i + 1}").dofadr[0] for i in range(n_links)]
    idx_phi = [[model.joint(f"phi_{i + 1}_{j + 1}").dofadr[0] for j in range(N)] for i in range(n_links)]
    tip_body = model.body(f"bar_{n_links}_{N}").id
    for i in range(n_links):
        data.qpos[idx_theta[i]] = theta0[i]
        for j in range(N):
            data.qpos[idx_phi[i][j]] = phi0[i][j]
    mujoco.mj_forward(model, data)
    sub = int(round(step / model.opt.timestep))
    if abs(sub * model.opt.timestep - step) > 1e-12 * step:
        raise ValueError("the communication step must be a whole number of MuJoCo steps")
    n_out = int(round(stop_time / step))
    rec = {k: [] for k in ("time", "theta", "phi", "dtheta", "dphi")}

    def record(t):
        rec["time"].append(t)
        rec["theta"].append([data.qpos[k] for k in idx_theta])
        rec["dtheta"].append([data.qvel[k] for k in idx_theta])
        rec["phi"].append([[data.qpos[k] for k in row] for row in idx_phi])
        rec["dphi"].append([[data.qvel[k] for k in row] for row in idx_phi])

    record(0.0)
    for n in range(n_out):
        t = n * step
        data.qfrc_applied[:] = 0.0
        data.xfrc_applied[:] = 0.0
        if inputs is not None:
            u = inputs(t)
            for i in range(n_links):
                data.qfrc_applied[idx_theta[i]] = u.get("tau", np.zeros(n_links))[i]
                for j in range(N):
                    data.qfrc_applied[idx_phi[i][j]] = np.asarray(u.get("M", np.zeros((n_links, N))))[i, j]
            F = u.get("F_tip", np.zeros(2))
            data.xfrc_applied[tip_body, :3] = [F[0], F[1], 0.0]
        for _ in range(sub):
            mujoco.mj_step(model, data)
        record((n + 1) * step)
    out = {k: np.asarray(v, float) for k, v in rec.items()}
    # MuJoCo resets a diverged state and goes on: its warnings say whether it did
    out["warnings"] = {int(k): int(data.warning[k].number) for k in range(len(data.warning)) if data.warning[k].number}
    return out


#: Per-link parameters that differ on every link (link 1, link 2), so that a parameter of one
#: link read for the other shows: Rayleigh damping c (N m s), EI (N m^2), m_link (kg), m_hub
#: (kg), J_hub (kg m^2). Link 1 keeps the paper's values.
PER_LINK = {"c": (0.15, 0.05), "EI": (6.6667, 3.0), "m_link": (0.3924, 0.25), "m_hub": (1.0, 0.6),
            "J_hub": (0.1, 0.04)}


def compare_with_fmu(fmu, n_links: int, n_segments: int, discretization: str = "paper", stop_time: float = 1.0,
                     step: float = 1e-3, theta0=None, phi0=None, inputs=None, c=0.15, J_payload=0.005,
                     gravity=0.0, timestep=1e-5, EI=6.6667, m_link=0.3924, m_hub=1.0, J_hub=0.1) -> dict:
    """The plant FMU and the MuJoCo chain of the same arm from the same start with the same held
    inputs: the largest difference of each of ``theta``, ``phi`` (and their rates) over the run,
    relative to that signal's largest magnitude (its amplitude).

    ``c``, ``EI``, ``m_link``, ``m_hub``, ``J_hub``: a value for every link or a sequence of one
    per link (:data:`PER_LINK` differs per link), given to both the FMU and MuJoCo."""
    from harness.verification.plant_run import run_plant

    n, N = n_links, n_segments
    theta0 = np.zeros(n) if theta0 is None else np.asarray(theta0, float)
    phi0 = np.zeros((n, N)) if phi0 is None else np.asarray(phi0, float)
    start = {"gravity": gravity, "J_payload": J_payload, "tolerance": 1e-11, "integrator": "DOPRI5"}
    per = {k: np.broadcast_to(np.asarray(v, float), (n,)) for k, v in
           (("c", c), ("EI", EI), ("m_link", m_link), ("m_hub", m_hub), ("J_hub", J_hub))}
    for i in range(n):
        start.update({f"k_f[{i + 1}]": 0.0, f"theta0[{i + 1}]": float(theta0[i])})
        start.update({f"{k}[{i + 1}]": float(v[i]) for k, v in per.items()})
        start.update({f"phi0[{i + 1},{j + 1}]": float(phi0[i, j]) for j in range(N)})

    def fmu_inputs(t):
        u = inputs(t)
        d = {f"tau[{i + 1}]": float(u.get("tau", np.zeros(n))[i]) for i in range(n)}
        M = np.asarray(u.get("M", np.zeros((n, N))))
        d.update({f"M[{i + 1},{j + 1}]": float(M[i, j]) for i in range(n) for j in range(N)})
        F = u.get("F_tip", np.zeros(2))
        d.update({"F_tip_x": float(F[0]), "F_tip_y": float(F[1])})
        return d

    r = run_plant(fmu, start, stop_time=stop_time, step=step, inputs=None if inputs is None else fmu_inputs)
    mj = simulate(mjcf(n, N, discretization, c=per["c"], J_payload=J_payload, gravity=gravity, timestep=timestep,
                       EI=per["EI"], m_link=per["m_link"], m_hub=per["m_hub"], J_hub=per["J_hub"]),
                  n, N, theta0, phi0, stop_time, step, inputs)
    out = {"warnings": mj["warnings"], "fmu": r, "mujoco": mj}
    for name, rate in (("theta", ""), ("phi", ""), ("dtheta", "d"), ("dphi", "d")):
        base = name[len(rate):]
        cols = ([f"{name}[{i + 1}]" for i in range(n)] if base == "theta"
                else [f"{name}[{i + 1},{j + 1}]" for i in range(n) for j in range(N)])
        a = np.column_stack([r[c] for c in cols])
        b = mj[name].reshape(len(mj["time"]), -1)
        scale = np.max(np.abs(b), axis=0)
        keep = scale > 0
        out[f"{name}_error"] = float(np.max(np.abs(a - b)[:, keep] / scale[keep])) if keep.any() else 0.0
        out[f"{name}_amplitude"] = float(scale.max())
    return out


def linear_poles(n_links: int, n_segments: int, theta0, L=0.5, EI=6.6667, m_link=0.3924, c=0.15, m_hub=1.0,
                 J_hub=0.1, m_payload=0.1, J_payload=0.005) -> np.ndarray:
    """Poles (1/s) of MuJoCo's chain linearized at rest at the joint angles ``theta0`` with straight
    links (paper discretization, no friction): the eigenvalues of ``[[0, I], [-M^-1 K, -M^-1 C]]``
    with ``M`` MuJoCo's joint-space mass matrix (``mj_fullM``) and ``K``, ``C`` its hinges'
    stiffness and damping (the springs' ``b cos 0 = b``, Rayleigh ``c``). MuJoCo's hinges are the
    joint and spring angles themselves, and poles do not depend on the coordinates, so they
    compare directly with any other linearization of the same arm. Sorted by imaginary part, then
    real part."""
    import mujoco

    xml = mjcf(n_links, n_segments, "paper", L=L, EI=EI, m_link=m_link, c=c, m_hub=m_hub, J_hub=J_hub,
               m_payload=m_payload, J_payload=J_payload)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    for i in range(n_links):
        data.qpos[model.joint(f"theta_{i + 1}").qposadr[0]] = theta0[i]
    mujoco.mj_forward(model, data)
    nv = model.nv
    M = np.zeros((nv, nv))
    mujoco.mj_fullM(model, data, M) if not hasattr(data, "qM") else mujoco.mj_fullM(model, M, data.qM)
    K = np.diag(np.asarray(model.jnt_stiffness, float)[model.dof_jntid])
    C = np.diag(np.asarray(model.dof_damping, float))
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((nv, nv)), np.eye(nv)], [-Minv @ K, -Minv @ C]])
    lam = np.linalg.eigvals(A)
    return lam[np.lexsort((lam.real, lam.imag))]
