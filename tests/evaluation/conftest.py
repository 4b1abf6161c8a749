"""Fixtures of the evaluation tests."""

import pytest
from eval_rows import make_rows


@pytest.fixture
def rows():
    return make_rows()
