"""``python -m sb3_symvd.zoo train|optimize|enjoy ...`` (see :mod:`sb3_symvd.zoo.cli`).

Exit status: 0 done; 1 the job ran and failed (:class:`ZooRunError`, e.g. no trial completed, or an error in
training); 2 bad input, found before anything was built (:class:`ZooConfigError`, a missing extra).
"""

import sys

from sb3_symvd.zoo.cli import run

if __name__ == "__main__":
    sys.exit(run())
