"""``python -m services PROFILE``: the extras of a profile's services, comma-separated
(``deploy/setup PROFILE``; the standard library only)."""

import sys

from services import profile_extras

print(",".join(profile_extras(sys.argv[1])))
