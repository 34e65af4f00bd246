"""A laser line scanner: a camera, a laser line and a moving stage.

The chain (one module each):

1. **Frames** (:mod:`.scanner`) from OpenCV's ``VideoCapture`` (a camera index or a video file)
   or a folder of images (sorted by name); grey, one colour channel, or a colour camera's Bayer
   raw frame demosaiced by OpenCV (:mod:`.frames`).
2. **Stripe centre per image column**, sub-pixel (:mod:`.peaks`, :mod:`.stripe`): candidate
   peaks in every column, measured (prominence over their own surroundings, width at half
   prominence); the stripe chosen among them by what a laser line is: as narrow as a line,
   continuous across neighbouring columns, and clearly the brightest line-like thing in its
   columns. Reflections, ambient blobs and second lines are rejected and counted; a column with
   two comparable candidates reports none. Interlaced frames with motion between the fields
   and motion-blurred frames are rejected with a :class:`FrameRejected` naming the cause.
3. **Laser-plane calibration** from checkerboard views (:mod:`.calibration`): each view's
   board pose by ``cv2.findChessboardCorners`` and ``cv2.solvePnP``; the stripe pixels on the
   board are intersected with the board's plane; a plane ``n . X = d`` is fitted to all of them
   (centroid and SVD, with outlier rejection, :mod:`.plane`). Views must differ in orientation.
4. **Ray-plane triangulation** (:mod:`.geometry`): for the undistorted pixel,
   ``r = ((u - cx)/fx, (v - cy)/fy, 1)`` and ``X = (d / (n . r)) r`` in the camera frame.
5. **Stage motion** gives the third axis (:mod:`.scanner`): a fixed step or positions read from
   a file, along a direction ``v`` of the camera frame; the scanner frame is the camera frame
   at stage position 0, so a point X seen at position s is ``X + s v`` when the sensor moves
   (``X - s v`` when the object moves).
"""

from __future__ import annotations

from .calibration import LaserPlaneCalibration, calibrate_laser_plane
from .frames import to_gray
from .geometry import pixel_rays, triangulate
from .plane import LaserPlane, fit_plane
from .rangegrid import RangeGrid, read_range_grid
from .scanner import LaserLineCapture, LaserScanResult, StageMotion, StripeProfile
from .stripe import FrameRejected, StripeDetection, StripeSettings, detect_stripe, stripe_centres

__all__ = [
    "FrameRejected",
    "LaserLineCapture",
    "LaserPlane",
    "LaserPlaneCalibration",
    "LaserScanResult",
    "RangeGrid",
    "StageMotion",
    "StripeDetection",
    "StripeProfile",
    "StripeSettings",
    "calibrate_laser_plane",
    "detect_stripe",
    "fit_plane",
    "pixel_rays",
    "read_range_grid",
    "stripe_centres",
    "to_gray",
    "triangulate",
]
