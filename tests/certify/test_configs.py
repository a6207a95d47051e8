import pytest

from fearl.certify.configs import CrossCheckConfig, EnumerateConfig, EproveConfig, resolve
from fearl.config import from_mapping
from fearl.errors import ConfigError


def test_paper_defaults_resolve():
    c = EproveConfig()
    assert (c.points, c.box_budget, c.max_depth, c.rho, c.delta) == (3500, 4161, 20, 0.005, 0.9999)
    d = c.resolved()
    assert d["n_points"] == 3500 and d["max_boxes"] == 4161


def test_n_from_budget():
    c = EproveConfig(n_points=None, max_boxes=1)
    assert c.points == 1838


def test_too_few_points_is_an_error():
    with pytest.raises(ValueError, match="too few"):
        EproveConfig(n_points=2000, max_boxes=5000)
    with pytest.raises(ValueError, match="even for one box"):
        EproveConfig(n_points=100)


def test_unknown_keys_rejected():
    with pytest.raises(ConfigError, match="n_point"):
        from_mapping(EproveConfig, {"n_point": 5})
    with pytest.raises(ConfigError):
        resolve(EnumerateConfig, {"depth": 3}, "enumerate")
    with pytest.raises(ConfigError):
        resolve(CrossCheckConfig, {"engine": "foo"}, "cross_check")


def test_frozen():
    c = EnumerateConfig()
    with pytest.raises(Exception):
        c.max_depth = 3  # type: ignore[misc]
