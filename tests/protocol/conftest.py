"""Fixtures shared by the protocol tests."""

import pytest

from .protocol_oracles import bitwise_crc8_autosar


@pytest.fixture(scope="session")
def crc8_oracle():
    return bitwise_crc8_autosar
