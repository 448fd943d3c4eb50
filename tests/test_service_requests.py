"""How a scoring call is cut into requests for the reward service's replicas (no Ray needed)."""

from __future__ import annotations

import numpy as np
import pytest

from tadpol.service import episode_requests

LENGTHS = [250, 301, 97, 400, 333, 167]


def _episodes(lengths, interleaved=False):
    ids = np.repeat(np.arange(len(lengths)), lengths)
    return np.random.default_rng(0).permutation(ids) if interleaved else ids


@pytest.mark.parametrize("interleaved", [False, True])
@pytest.mark.parametrize("parts, max_rows", [(1, 4096), (2, 4096), (3, 4096), (2, 500), (1, 300)])
def test_requests_hold_whole_episodes_and_every_row_once(parts, max_rows, interleaved):
    ids = _episodes(LENGTHS, interleaved)
    requests = episode_requests(ids, parts, max_rows)
    rows = np.concatenate(requests)
    assert sorted(rows.tolist()) == list(range(len(ids)))  # every row once
    for r in requests:
        assert (np.diff(r) > 0).all()  # ascending: each request keeps the call's row order
        for episode in np.unique(ids[r]):  # an episode's rows all in this request
            assert (ids[r] == episode).sum() == LENGTHS[episode]
    # At least one request per replica (there are more episodes than replicas), and at least
    # ceil(rows / max_rows) of them.
    assert len(requests) == max(parts, -(-len(ids) // max_rows))


def test_requests_are_balanced_longest_episode_first():
    # By hand, each episode (longest first) to the request with fewer rows so far (the first on
    # ties): 400 -> A; 333 -> B; 301 -> B (333 < 400); 250 -> A (400 < 634); 167 -> B (634 < 650);
    # 97 -> A (650 < 801). A = episodes {0, 2, 3}, 747 rows; B = {1, 4, 5}, 801 rows.
    ids = _episodes(LENGTHS)
    a, b = episode_requests(ids, 2, 4096)
    assert sorted(set(ids[a].tolist())) == [0, 2, 3] and sorted(set(ids[b].tolist())) == [1, 4, 5]
    assert (len(a), len(b)) == (747, 801)


def test_one_request_is_the_call_as_it_came_and_a_long_episode_stays_whole():
    ids = _episodes(LENGTHS)
    (whole,) = episode_requests(ids, 1, 4096)
    assert whole.tolist() == list(range(len(ids)))
    # max_rows 300: six requests at least (1548 rows); the 400- and 333-row episodes are not cut.
    requests = episode_requests(ids, 1, 300)
    assert sorted(len(r) for r in requests)[-2:] == [333, 400]
    assert episode_requests(np.array([], dtype=np.int64), 2, 4096) == []
