"""
RViz view of the calibration: each sensor's window samples and its fitted ellipsoid.

Raw samples lie on the ellipsoid ``|matrix @ (raw - offset)| = field``. Fields differ by
orders of magnitude (9.8 m/s^2, 50e-6 T), so each sensor is drawn scaled to a radius of
about one metre and the sensors are placed side by side along x.
"""
from calib3d_ros.ros.conversions import nanoseconds_to_stamp
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
import numpy as np
from scipy.spatial.transform import Rotation
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

DISPLAY_RADIUS_M = 1.0
SENSOR_SPACING_M = 3.0
_COLORS = {'accel': (0.2, 0.6, 1.0), 'mag': (1.0, 0.5, 0.1), 'gyro': (0.5, 0.9, 0.3)}


def ellipsoid_axes(estimate):
    """
    Return ``(centre, semi_axes, rotation)`` of the raw-space ellipsoid of a 3D estimate.

    The unit sphere maps to raw space by ``raw = offset + field * inv(matrix) @ u``; the
    singular value decomposition of ``inv(matrix)`` gives its axes whatever the matrix's
    symmetry.
    """
    inverse = np.linalg.inv(estimate.matrix)
    left, singular, _ = np.linalg.svd(inverse)
    if np.linalg.det(left) < 0.0:
        left[:, 2] = -left[:, 2]
    field = estimate.field if estimate.field > 0.0 else 1.0
    return np.array(estimate.offset, dtype=float), field * singular, left


def sensor_markers(sensor, samples, estimate, frame_id, stamp_ns, index, state=''):
    """
    Return the markers of one sensor: samples (POINTS), ellipsoid (SPHERE), label (TEXT).

    ``samples`` is (N, 3) raw values (a planar compass: (N, 2), drawn at z = 0). Markers of
    a sensor with neither samples nor a 3D calibration are DELETE actions, so stale shapes
    disappear from RViz.
    """
    samples = np.asarray(samples, dtype=float)
    if samples.size == 0:
        samples = np.zeros((0, 3))
    if samples.shape[1] == 2:
        samples = np.column_stack([samples, np.zeros(len(samples))])
    samples = samples[np.all(np.isfinite(samples), axis=1)]
    centre = np.zeros(3)
    if estimate.dim == 3:
        centre = np.array(estimate.offset, dtype=float)
    elif estimate.dim == 2:
        centre[:2] = estimate.offset
    scale = _display_scale(samples, estimate, centre)
    origin = np.array([index * SENSOR_SPACING_M, 0.0, 0.0])
    stamp = nanoseconds_to_stamp(stamp_ns)
    red, green, blue = _COLORS.get(sensor, (0.8, 0.8, 0.8))
    namespace = f'calib3d/{sensor}'

    points = Marker(ns=namespace, id=0, type=Marker.POINTS)
    points.header.frame_id, points.header.stamp = frame_id, stamp
    points.pose.orientation.w = 1.0
    points.scale = Vector3(x=0.02, y=0.02, z=0.0)
    points.color = ColorRGBA(r=red, g=green, b=blue, a=1.0)
    if len(samples):
        shown = origin + (samples - centre) * scale
        points.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in shown]
    else:
        points.action = Marker.DELETE

    shape = Marker(ns=namespace, id=1, type=Marker.SPHERE)
    shape.header.frame_id, shape.header.stamp = frame_id, stamp
    shape.color = ColorRGBA(r=red, g=green, b=blue, a=0.25)
    if estimate.dim == 3 and estimate.model != 'identity':
        _, semi_axes, rotation = ellipsoid_axes(estimate)
        x, y, z, w = Rotation.from_matrix(rotation).as_quat()
        shape.pose = Pose(position=Point(x=float(origin[0]), y=0.0, z=0.0),
                          orientation=Quaternion(x=float(x), y=float(y), z=float(z),
                                                 w=float(w)))
        diameters = 2.0 * semi_axes * scale
        shape.scale = Vector3(x=float(diameters[0]), y=float(diameters[1]),
                              z=float(diameters[2]))
    else:
        shape.action = Marker.DELETE

    label = Marker(ns=namespace, id=2, type=Marker.TEXT_VIEW_FACING)
    label.header.frame_id, label.header.stamp = frame_id, stamp
    label.pose.position = Point(x=float(origin[0]), y=0.0, z=1.4 * DISPLAY_RADIUS_M)
    label.pose.orientation.w = 1.0
    label.scale.z = 0.15
    label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    label.text = f'{sensor}: {state or estimate.model}'
    return [points, shape, label]


def calibration_markers(processor, frame_id, stamp_ns):
    """Return the MarkerArray of the accelerometer and magnetometer of a processor."""
    array = MarkerArray()
    for index, sensor in enumerate(('accel', 'mag')):
        channel = processor.channels[sensor]
        array.markers.extend(sensor_markers(
            sensor, processor.display_samples(sensor), channel.applied, frame_id, stamp_ns,
            index, state=processor.learning_counts(sensor)['state']))
    return array


def _display_scale(samples, estimate, centre):
    if estimate.model != 'identity' and estimate.field > 0.0:
        radius = estimate.field * float(np.max(np.abs(np.linalg.svd(
            np.linalg.inv(estimate.matrix), compute_uv=False))))
    elif len(samples):
        radius = float(np.median(np.linalg.norm(samples - centre, axis=1)))
    else:
        radius = 0.0
    return DISPLAY_RADIUS_M / radius if radius > 0.0 and np.isfinite(radius) else 1.0
