"""The fixed camera: RGB 48x64 uint8 from PyBullet's TinyRenderer (no GPU, no display needed)."""
from dataclasses import dataclass

import numpy as np
from hip_lite.envs.bullet import p


NEAR, FAR = 0.05, 5.0   # the clipping planes (m)


@dataclass(frozen=True)
class Camera:
    height: int = 48
    width: int = 64
    eye: tuple = (0.95, 0.0, 0.70)      # in front of the robot, looking back at it over the table
    target: tuple = (0.36, 0.0, 0.06)
    fov_deg: float = 36.0

    def matrices(self):
        """PyBullet view and projection matrices."""
        view = p.computeViewMatrix(self.eye, self.target, (0, 0, 1))
        proj = p.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, NEAR, FAR)
        return view, proj

    def _capture(self, client: int) -> tuple:
        """PyBullet's TinyRenderer image of the scene: (rgba, depth buffer), flat."""
        view, proj = self.matrices()
        _, _, rgba, depth, _ = p.getCameraImage(self.width, self.height, view, proj, shadow=0,
                                                lightDirection=(0.4, -0.3, 1.0),
                                                renderer=p.ER_TINY_RENDERER,
                                                flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=client)
        return rgba, depth

    def render(self, client: int) -> np.ndarray:
        """An (H, W, 3) uint8 image of the scene."""
        rgba = self._capture(client)[0]
        return np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3].copy()

    def render_depth(self, client: int) -> np.ndarray:
        """(H, W) float32: the distance along the view axis (m) of what each pixel sees: the depth half of
        an RGB-D camera, for planners that are given one (SayCan's motion planner, as in the paper)."""
        buffer = np.asarray(self._capture(client)[1], dtype=np.float64).reshape(self.height, self.width)
        return (FAR * NEAR / (FAR - (FAR - NEAR) * buffer)).astype(np.float32)

    def unproject(self, col: float, row: float, depth: float) -> np.ndarray:
        """The world point (3,) that pixel (column, row) sees at view-axis distance `depth` (`render_depth`):
        the inverse of `project`."""
        view, proj = (np.array(m).reshape(4, 4).T for m in self.matrices())
        ndc_xy = np.array([2 * col / self.width - 1, 1 - 2 * row / self.height])
        # a point at distance d along the view axis has clip w = d, so its clip coordinates follow from ndc
        clip_z = (proj[2, 2] * -depth + proj[2, 3])
        clip = np.array([ndc_xy[0] * depth, ndc_xy[1] * depth, clip_z, depth])
        world = np.linalg.inv(proj @ view) @ clip
        return world[:3] / world[3]

    def project(self, point) -> tuple[float, float]:
        """Pixel (column, row) of a world point: used to check what 'left' means on screen."""
        view, proj = self.matrices()
        v = np.array(view).reshape(4, 4).T @ np.append(point, 1.0)
        c = np.array(proj).reshape(4, 4).T @ v
        ndc = c[:3] / c[3]
        return (ndc[0] + 1) / 2 * self.width, (1 - ndc[1]) / 2 * self.height
