"""``python -m bench``: the benchmark harness (see bench/harness.py)."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from harness import main  # noqa: E402

sys.exit(main())
