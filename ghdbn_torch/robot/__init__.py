"""The simulated NAO: right-arm kinematics (pytorch-kinematics) and a tabletop scene (PyBullet).

Frames and units everywhere: the robot's ``base_link`` frame (x forward, y to the robot's left,
z up, torso fixed at the origin), metres, seconds, radians. The hand moves in a horizontal hover
plane above the table, so the scene is driven by table-plane (x-y) velocities like the 2-D scene:

>>> from ghdbn_torch.robot import NaoScene
>>> with NaoScene() as scene:                      # doctest: +SKIP
...     scene.reset(generator=0)
...     scene.move_hand([0.05, 0.0], dt=1 / 30)     # m/s for s
...     scene.hand_xy(), scene.object_xy(), scene.target_xy(), scene.contact()

Modules: :mod:`.urdf` (the qibullet URDF and its mesh-free copy), :mod:`.arm` (:class:`NaoArm`:
FK, Jacobians, damped-least-squares IK), :mod:`.workspace` (table geometry, reachable sector,
random layouts), :mod:`.scene` (:class:`NaoScene`), :mod:`.video` (recording), :mod:`.demo`
(a scripted pick-and-place).
"""

from .arm import ARM_JOINTS, IKResult, NaoArm
from .demo import Episode, pick_and_place
from .scene import CAMERAS, CameraSpec, NaoScene
from .urdf import default_cache_dir, mesh_free_urdf_text, nao_urdf_path, nao_urdf_text, primitive_urdf_path
from .video import VideoRecorder, read_video
from .workspace import TabletopLayout, TableWorkspace, sample_tabletop

__all__ = [
    "ARM_JOINTS",
    "CAMERAS",
    "CameraSpec",
    "Episode",
    "IKResult",
    "NaoArm",
    "NaoScene",
    "TableWorkspace",
    "TabletopLayout",
    "VideoRecorder",
    "default_cache_dir",
    "mesh_free_urdf_text",
    "nao_urdf_path",
    "nao_urdf_text",
    "pick_and_place",
    "primitive_urdf_path",
    "read_video",
    "sample_tabletop",
]
