"""RViz markers: the drawn ellipsoid is the one the samples lie on; empty sensors delete."""
from calib3d_ros.estimation.calibration_model import CalibrationEstimate
from calib3d_ros.ros.markers import (
    calibration_markers, DISPLAY_RADIUS_M, ellipsoid_axes, sensor_markers)
import numpy as np
from scipy.spatial.transform import Rotation
from test_node_processor import feed, make_processor
from test_node_stream import default_truth, make_stream
from visualization_msgs.msg import Marker


def test_ellipsoid_axes_match_the_raw_samples():
    truth = default_truth().mag
    directions = Rotation.random(200, random_state=3).apply([1.0, 0.0, 0.0])
    raw = directions * truth.field @ np.linalg.inv(truth.matrix).T + truth.offset
    centre, semi_axes, rotation = ellipsoid_axes(truth)
    local = (raw - centre) @ rotation / semi_axes
    assert np.allclose(np.linalg.norm(local, axis=1), 1.0)
    assert np.isclose(np.linalg.det(rotation), 1.0)


def test_sensor_markers_scale_to_the_display_radius():
    truth = default_truth().mag
    samples = truth.offset + np.array([[truth.field, 0.0, 0.0]]) @ np.linalg.inv(truth.matrix).T
    points, shape, label = sensor_markers('mag', samples, truth, 'imu_link', 5, index=1)
    assert points.action == Marker.ADD and len(points.points) == 1
    assert shape.action == Marker.ADD
    assert np.isclose(max(shape.scale.x, shape.scale.y, shape.scale.z), 2.0 * DISPLAY_RADIUS_M)
    assert label.text.startswith('mag:') and shape.pose.position.x == 3.0


def test_nothing_known_deletes_and_planar_is_drawn_flat():
    identity = CalibrationEstimate.identity('accel')
    points, shape, _ = sensor_markers('accel', np.zeros((0, 3)), identity, 'imu_link', 0, 0)
    assert points.action == Marker.DELETE and shape.action == Marker.DELETE
    planar = CalibrationEstimate(sensor='mag', model='ellipse', offset=[1e-6, 2e-6],
                                 matrix=np.eye(2), field=2e-5)
    points, shape, _ = sensor_markers('mag', np.array([[2e-5, 1e-6]]), planar, 'f', 0, 0)
    assert points.points[0].z == 0.0 and shape.action == Marker.DELETE


def test_processor_markers_after_learning():
    processor = make_processor(markers={'enabled': True})
    feed(processor, make_stream(default_truth(), duration_s=8.0, seed=41))
    array = calibration_markers(processor, 'imu_link', 1_000_000_000)
    by_namespace = {(m.ns, m.id): m for m in array.markers}
    mag_points = by_namespace[('calib3d/mag', 0)]
    assert mag_points.action == Marker.ADD and len(mag_points.points) > 50
    assert by_namespace[('calib3d/mag', 1)].action == Marker.ADD
    assert all(m.header.frame_id == 'imu_link' for m in array.markers)
