import sys
from pathlib import Path

# The fakes module lives beside the tests (no tests/__init__.py: the package
# name "master" must stay the real one).
sys.path.insert(0, str(Path(__file__).parent))
