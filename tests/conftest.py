"""Fixtures shared by the test files."""

import pytest
import torch as th


@pytest.fixture
def one_thread():
    """Torch on one thread for the duration of a test: small models train faster so, and two
    test workers on the two cores do not fight over threads. A file that wants it for every test
    sets ``pytestmark = pytest.mark.usefixtures("one_thread")``."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)
