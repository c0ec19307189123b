"""The static check that a pickle holds plain data before a library's loader unpickles it."""
import collections
import pickle

import pytest

from moto_rl.utils.plain_pickle import check_plain_pickle


@pytest.mark.parametrize("protocol", [0, 2, pickle.HIGHEST_PROTOCOL])
def test_plain_data_passes(tmp_path, protocol):
    path = tmp_path / "state.pkl"
    path.write_bytes(pickle.dumps({"version": 1, "capacity": 0, "queue": (), "x": [1.5, "s", None, True]},
                                  protocol=protocol))
    check_plain_pickle(path)


@pytest.mark.parametrize("protocol", [0, 2, pickle.HIGHEST_PROTOCOL])
def test_a_pickle_that_names_a_class_is_refused(tmp_path, protocol):
    path = tmp_path / "state.pkl"
    path.write_bytes(pickle.dumps({"queue": collections.OrderedDict(a=1)}, protocol=protocol))
    with pytest.raises(ValueError, match="state.pkl names or calls Python objects.*GLOBAL"):
        check_plain_pickle(path)


def test_garbage_is_not_a_pickle(tmp_path):
    path = tmp_path / "state.pkl"
    path.write_bytes(b"\x00not a pickle")
    with pytest.raises(ValueError, match="state.pkl is not a readable pickle"):
        check_plain_pickle(path)
