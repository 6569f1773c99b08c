import sys
from pathlib import Path

# the closed-loop harness (tests/closed_loop.py) is a test helper, not part of the package
sys.path.insert(0, str(Path(__file__).parent))


def pytest_collection_modifyitems(items):
    """The tests that listen on ADS's fixed port (test_rig_ads.py, one at a time by a lock)
    first. Under -n (--dist worksteal, pyproject.toml) each worker starts at the front of its
    own part of the collection and an idle one takes tests from the back of another's queue,
    so these run back to back on one worker instead of one waiting for another's."""
    items.sort(key=lambda item: item.path.name != "test_rig_ads.py")  # (a stable sort)
