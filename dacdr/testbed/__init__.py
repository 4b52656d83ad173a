"""The MuJoCo testbed: spacecraft composed with dm_control.mjcf, moved by thrusters, with
Hill-frame forces and disturbance wrenches evaluated at every RK4 stage.

This is the only part of dacdr that imports mujoco and dm_control.  It chooses
``MUJOCO_GL`` (EGL, else OSMesa; see :mod:`dacdr.gl`) before they are imported, so that
nothing tries to open a window on a headless machine.
"""

from dacdr.gl import select_gl

select_gl(required=False)
