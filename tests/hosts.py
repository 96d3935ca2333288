"""Where the outside hosts the suite tests against live: the shared kit beside the repository
(`../shared/hosts`: fmusim's build script and the DCP conformance kit), or $PMP_SHARED_HOSTS."""
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_HOSTS = Path(os.environ.get("PMP_SHARED_HOSTS") or REPO.parent / "shared" / "hosts")
FMUSIM_SCRIPT = SHARED_HOSTS / "build-fmusim.sh"
DCP_KIT = SHARED_HOSTS / "dcp"
