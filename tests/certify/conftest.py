import pytest

from certify_nets import halfplane_net, sliver_net


@pytest.fixture
def halfplane():
    return halfplane_net()


@pytest.fixture
def sliver():
    return sliver_net()
