"""Shared pytest configuration."""


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "golden: compares every preset's outputs with tests/golden/golden.json "
        "(runs by default; deselect with -m 'not golden')")
