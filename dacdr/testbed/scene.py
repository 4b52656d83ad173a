"""Compose an experiment's scene with dm_control.mjcf: one attached spacecraft per agent.

Names inside each attached model are namespaced automatically (``agent_3/bus``); the code
keeps element handles and reads ids through ``physics.bind``.  The scene is built and
compiled once per run; the compiled ``MjModel`` is then stepped directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

import dacdr.testbed  # noqa: F401  (sets MUJOCO_GL before dm_control is imported)
from dm_control import mjcf

from dacdr.assets import mjcf_dir
from dacdr.testbed.callbacks import suspended

__all__ = ["Scene", "build_scene", "THRUSTERS", "LEADER_RGBA", "FOLLOWER_RGBA"]

#: thruster site names in the order of the logged thrust array
THRUSTERS = ("px_a", "px_b", "nx_a", "nx_b", "py_a", "py_b", "ny_a", "ny_b", "pz_a", "pz_b", "nz_a", "nz_b")
LEADER_RGBA = (0.95, 0.75, 0.15, 1.0)     # gold hull for leaders
FOLLOWER_RGBA = (0.78, 0.8, 0.84, 1.0)    # grey hull for followers
LEADER_MARKER = (0.9, 0.2, 0.15, 1.0)


@dataclass
class Scene:
    """The compiled scene and the index arrays of each agent (ascending agent id)."""

    physics: "mjcf.Physics"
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
    """
    scene = mjcf.from_path(str(mjcf_dir() / "scene.xml"))
    scene.option.timestep = physics_dt
    joints, buses, frames = [], [], []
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
        joints.append(frame.add("freejoint"))
        buses.append(bus)
        frames.append(sc)
    if chief:
        body = scene.worldbody.add("body", name="chief")
        body.add("inertial", pos=[0, 0, 0], mass=1.0, diaginertia=[1.0, 1.0, 1.0])
        for name, axis in (("chief_x", [1, 0, 0]), ("chief_y", [0, 1, 0]), ("chief_z", [0, 0, 1])):
            body.add("joint", name=name, type="slide", axis=axis, limited=False, damping=0, armature=0)
    # what Physics.from_mjcf_model does, keeping the XML (writing it costs as much as compiling)
    xml = scene.to_xml_string()
    with suspended():
        physics = mjcf.Physics.from_xml_string(xml_string=xml, assets=scene.get_assets())
    m, d = physics.model.ptr, physics.data.ptr
    jb = physics.bind(joints)
    sites0 = [frames[0].find("site", f"thruster_{t}") for t in THRUSTERS]
    sb = physics.bind(sites0)
    bus0 = physics.bind(buses[0])
    mujoco.mj_kinematics(m, d)
    R0 = d.xmat[bus0.element_id].reshape(3, 3)
    pos = (np.asarray(sb.xpos) - d.xpos[bus0.element_id]) @ R0
    axis = np.asarray(sb.xmat).reshape(-1, 3, 3)[:, :, 2] @ R0     # site z axes, body frame
    return Scene(physics=physics, model=m, data=d, agents=tuple(agents),
                 qpos_adr=np.asarray(jb.qposadr, int).ravel(), dof_adr=np.asarray(jb.dofadr, int).ravel(),
                 body_id=np.asarray(physics.bind(buses).element_id, int).ravel(),
                 thruster_pos=pos, thruster_axis=axis, mjcf_xml=xml)
