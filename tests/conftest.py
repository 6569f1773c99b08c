import sys
from pathlib import Path

# the closed-loop harness (tests/closed_loop.py) is a test helper, not part of the package
sys.path.insert(0, str(Path(__file__).parent))
