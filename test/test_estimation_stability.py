"""The paper's Table I on simulated wrist motion: spread, and low-motion estimates flagged."""
from calib3d_ros.estimation import synthetic_samples as synthetic
from calib3d_ros.estimation.stability import PAPER_COUNTS, stability_table
import numpy as np
import pytest


@pytest.fixture(scope='module')
def wrist_samples():
    rng = np.random.default_rng(0)
    directions = synthetic.wrist_path_directions(5800, rng, 15.0)
    return synthetic.make_samples(directions, [10.0, -5.0, 20.0], np.eye(3), 50.0, 0.25,
                                  rng).raw


def test_spread_below_the_papers_and_little_motion_flagged(wrist_samples):
    table = stability_table(wrist_samples, 'mag')
    assert [row.count for row in table.rows] == list(PAPER_COUNTS)
    # The paper saw 0.5 % to 2.8 % of the radius.
    assert table.radius_spread < 0.01
    assert table.offset_spread < 0.01
    first = table.rows[0]
    assert not first.confident
    assert first.note.startswith('too little motion')
    assert table.rows[-1].confident
    text = table.to_markdown('uT')
    assert '| 200 | sphere |' in text and 'too little motion' in text


def test_paper_method_and_known_field(wrist_samples):
    paper = stability_table(wrist_samples, 'mag', method='paper', counts=(1000, 3000, 5800))
    assert all(row.estimate.model == 'sphere' for row in paper.rows)
    # 'full' is the paper's asymmetric fit, as in fit --method paper (it gave a sphere).
    for model in ('axis', 'full'):
        asymmetric = stability_table(wrist_samples, 'mag', method='paper', model=model,
                                     counts=(3000,))
        assert asymmetric.rows[0].estimate.model != 'sphere'
    known = stability_table(wrist_samples, 'mag', model='offset', field=50.0,
                            counts=(1000, 3000, 5800))
    assert all(row.confident for row in known.rows)
    assert known.offset_spread < 0.005


def test_bad_arguments(wrist_samples):
    with pytest.raises(ValueError):
        stability_table(wrist_samples, 'mag', counts=(10 ** 6,))
    with pytest.raises(ValueError):
        stability_table(wrist_samples[:, 0], 'mag')
    with pytest.raises(ValueError):
        stability_table(wrist_samples, 'mag', method='magic')
