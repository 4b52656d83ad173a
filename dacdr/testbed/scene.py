"""An experiment's scene as dm_control.mjcf composes it: one attached spacecraft per agent.

Names inside each attached model are namespaced (``agent_3/bus``); the code finds ids by
name in the compiled model.  The scene is built and compiled once per run; the compiled
``MjModel`` is then stepped directly.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

import dacdr.testbed  # noqa: F401  (sets MUJOCO_GL before dm_control is imported)
from dm_control import mjcf

from dacdr.assets import mjcf_dir
from dacdr.testbed.callbacks import suspended

__all__ = ["Scene", "build_scene", "compose_xml", "scene_xml", "THRUSTERS", "LEADER_RGBA", "FOLLOWER_RGBA"]

#: thruster site names in the order of the logged thrust array
THRUSTERS = ("px_a", "px_b", "nx_a", "nx_b", "py_a", "py_b", "ny_a", "ny_b", "pz_a", "pz_b", "nz_a", "nz_b")
LEADER_RGBA = (0.95, 0.75, 0.15, 1.0)     # gold hull for leaders
FOLLOWER_RGBA = (0.78, 0.8, 0.84, 1.0)    # grey hull for followers
LEADER_MARKER = (0.9, 0.2, 0.15, 1.0)


@dataclass
class Scene:
    """The compiled scene and the index arrays of each agent (ascending agent id)."""

    model: object            # mujoco.MjModel
    data: object             # mujoco.MjData
    agents: tuple
    qpos_adr: np.ndarray     # (n_agents,) start of each free joint in qpos
    dof_adr: np.ndarray      # (n_agents,) start of each free joint in qvel
    body_id: np.ndarray      # (n_agents,) the bus bodies (force targets)
    thruster_pos: np.ndarray  # (12, 3) body-frame positions
    thruster_axis: np.ndarray  # (12, 3) body-frame thrust directions
    mjcf_xml: str


def build_scene(agents, leaders, *, mass: float, inertia, physics_dt: float, positions=None,
                chief: bool = False, materials: bool = True) -> Scene:
    """Build and compile the formation scene.

    Parameters
    ----------
    agents : sequence of int
        All agent ids, ascending.
    leaders : sequence of int
        Leader ids (gold hulls, red markers).
    mass : float or (n_agents,) array
        kg (one per agent: a plant with ``[mismatch] mass``).
    inertia : (3,) or (n_agents, 3) array
        Principal inertia, kg m^2.
    physics_dt : float
        The physics step (s).
    positions : (n_agents, 3) array, optional
        Initial positions (m), Hill frame.
    chief : bool
        Add the chief of ``[orbit]`` after the spacecraft: a body of mass 1 without geoms on three
        slide joints (x, y, z), whose position and velocity are the chief's inertial state, scaled
        (:mod:`dacdr.orbit`), so that MuJoCo's RK4 integrates it with the spacecraft.
    materials : bool
        Keep each spacecraft's materials (three apiece).  False gives each geom its material's
        colour instead and no material at all: MuJoCo's renderer takes at most 999 materials beside
        a skybox, so a video of more than 332 spacecraft is made from such a scene.  The physics
        is the same either way.

    The scene's XML is dm_control's composition of it (:func:`compose_xml`), made without
    composing every spacecraft: dm_control composes a scene of one leader and one follower once
    per process (:func:`_template`), and each agent's part of its XML is that of its kind with
    its own name, mass, inertia and position written in as dm_control writes them.  The text is
    the same (``tests/test_testbed.py::test_the_scene_is_dm_controls_composition_bit_for_bit``),
    so is the model; at 1000 spacecraft it takes well under a second, where composing each takes
    some 25 s.
    """
    xml = scene_xml(agents, leaders, mass=mass, inertia=inertia, physics_dt=physics_dt, positions=positions,
                    chief=chief, materials=materials)
    with suspended():
        m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"agent_{a}/") for a in agents]
    bus = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"agent_{a}/bus") for a in agents], int)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"agent_{agents[0]}/thruster_{t}") for t in THRUSTERS]
    mujoco.mj_kinematics(m, d)
    R0 = d.xmat[bus[0]].reshape(3, 3)
    pos = (d.site_xpos[sites] - d.xpos[bus[0]]) @ R0
    axis = d.site_xmat[sites].reshape(-1, 3, 3)[:, :, 2] @ R0     # site z axes, body frame
    return Scene(model=m, data=d, agents=tuple(agents), qpos_adr=np.asarray(m.jnt_qposadr[jnt], int).ravel(),
                 dof_adr=np.asarray(m.jnt_dofadr[jnt], int).ravel(), body_id=bus, thruster_pos=pos,
                 thruster_axis=axis, mjcf_xml=xml)


def compose_xml(agents, leaders, *, mass: float, inertia, physics_dt: float, positions=None, chief: bool = False,
                materials: bool = True) -> str:
    """The scene's XML as dm_control's mjcf composes it, one attached spacecraft per agent
    (:func:`build_scene`'s parameters).  Names inside each attached model are namespaced
    automatically (``agent_3/bus``)."""
    scene = mjcf.from_path(str(mjcf_dir() / "scene.xml"))
    scene.option.timestep = physics_dt
    lead = set(leaders)
    masses = np.broadcast_to(np.asarray(mass, float), (len(agents),))
    inertias = np.broadcast_to(np.asarray(inertia, float), (len(agents), 3))
    for k, a in enumerate(agents):
        sc = mjcf.from_path(str(mjcf_dir() / "spacecraft.xml"))
        sc.model = f"agent_{a}"
        bus = sc.find("body", "bus")
        bus.inertial.mass = float(masses[k])
        bus.inertial.diaginertia = [float(v) for v in inertias[k]]
        if a in lead:
            sc.find("material", "hull").rgba = LEADER_RGBA
            sc.find("material", "marker").rgba = LEADER_MARKER
        if not materials:
            for geom in sc.find_all("geom"):
                if geom.material is not None:
                    geom.rgba = list(geom.material.rgba)
                    geom.material = None
            for mat in sc.find_all("material"):
                mat.remove()
        frame = scene.attach(sc)
        if positions is not None:
            frame.pos = list(np.asarray(positions[k], float))
        frame.add("freejoint")
    if chief:
        body = scene.worldbody.add("body", name="chief")
        body.add("inertial", pos=[0, 0, 0], mass=1.0, diaginertia=[1.0, 1.0, 1.0])
        for name, axis in (("chief_x", [1, 0, 0]), ("chief_y", [0, 1, 0]), ("chief_z", [0, 0, 1])):
            body.add("joint", name=name, type="slide", axis=axis, limited=False, damping=0, armature=0)
    if scene.get_assets():                          # pragma: no cover - the scene has no file assets
        raise RuntimeError("the scene has file assets: compose it with its assets")
    return scene.to_xml_string()


# ----------------------------------------------------------------------------- the template
#: sentinel values the template is composed with, each written once by dm_control as a number no
#: other attribute of the scene has (exact in binary, so written as they are)
_DT = 0.0078125
_IDS = (9999990, 9999991)                      # a leader, a follower
_MASS = (8761.25, 8762.25)
_INERTIA = ((7771.25, 7772.25, 7773.25), (7774.25, 7775.25, 7776.25))
_POS = ((6661.25, 6662.25, 6663.25), (6664.25, 6665.25, 6666.25))


def _g(values) -> str:
    """Numbers as dm_control writes them (``%.17g``, space-separated)."""
    return " ".join("%.17g" % float(v) for v in np.atleast_1d(values))


@functools.lru_cache(maxsize=8)
def _template(chief: bool, materials: bool, placed: bool) -> tuple:
    """dm_control's scene of one leader and one follower, cut into the skeleton and each agent's
    blocks: (the skeleton's pieces, {kind: that kind's blocks, one per piece gap}).  A block is
    every line of an agent at the agents' indentation, with what it encloses."""
    xml = compose_xml(list(_IDS), [_IDS[0]], mass=np.array(_MASS), inertia=np.array(_INERTIA), physics_dt=_DT,
                      positions=np.array(_POS) if placed else None, chief=chief, materials=materials)
    lines = xml.splitlines(keepends=True)
    segments: list[list] = []                  # [label, text]: "skeleton", or the agent's kind (0, 1)
    i = 0
    while i < len(lines):
        line = lines[i]
        kind = next((j for j, a in enumerate(_IDS) if f'"agent_{a}/' in line), None)
        j = i + 1
        if kind is not None and len(line) - len(line.lstrip()) == 4 and not line.rstrip().endswith("/>"):
            tag = line.strip()[1:].split()[0]          # the block goes on to its closing tag
            while not lines[j].startswith(f"    </{tag}>"):
                j += 1
            j += 1
        label = "skeleton" if kind is None or len(line) - len(line.lstrip()) != 4 else kind
        if segments and segments[-1][0] == label:
            segments[-1][1] += "".join(lines[i:j])
        else:
            segments.append([label, "".join(lines[i:j])])
        i = j
    labels = [lab for lab, _ in segments]
    gaps = (len(labels) - 1) // 3
    if labels != ["skeleton", *([0, 1, "skeleton"] * gaps)]:
        raise RuntimeError(f"the scene's template does not cut into a skeleton and two agents' blocks: {labels}")
    pieces = [segments[3 * g][1] for g in range(gaps + 1)]
    return pieces, {k: [segments[3 * g + 1 + k][1] for g in range(gaps)] for k in (0, 1)}


def scene_xml(agents, leaders, *, mass: float, inertia, physics_dt: float, positions=None, chief: bool = False,
              materials: bool = True) -> str:
    """:func:`compose_xml`'s text, from the template (:func:`build_scene`)."""
    pieces, blocks = _template(bool(chief), bool(materials), positions is not None)
    lead = set(leaders)
    n = len(agents)
    masses = np.broadcast_to(np.asarray(mass, float), (n,))
    inertias = np.broadcast_to(np.asarray(inertia, float), (n, 3))
    pos = None if positions is None else np.asarray(positions, float).reshape(n, 3)
    parts = [pieces[0].replace(f'timestep="{_g(_DT)}"', f'timestep="{_g(physics_dt)}"')]
    for b in range(len(pieces) - 1):
        out = []
        for k, a in enumerate(agents):
            kind = 0 if a in lead else 1
            text = blocks[kind][b].replace(f"agent_{_IDS[kind]}/", f"agent_{a}/")
            text = text.replace(f'mass="{_g(_MASS[kind])}"', f'mass="{_g(masses[k])}"')
            text = text.replace(f'diaginertia="{_g(_INERTIA[kind])}"', f'diaginertia="{_g(inertias[k])}"')
            if pos is not None:
                text = text.replace(f'pos="{_g(_POS[kind])}"', f'pos="{_g(pos[k])}"')
            out.append(text)
        parts.append("".join(out))
        parts.append(pieces[b + 1])
    return "".join(parts)
