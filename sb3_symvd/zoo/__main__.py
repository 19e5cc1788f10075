"""``python -m sb3_symvd.zoo train|optimize|enjoy ...`` (see :mod:`sb3_symvd.zoo.cli`).

Exit status: 0 done; 1 the job ran and failed (:class:`ZooRunError`, e.g. no trial completed, or an error in
training); 2 bad input, found before anything was built (:class:`ZooConfigError`, a missing extra).
"""

import sys

from sb3_symvd.extras import MissingExtraError
from sb3_symvd.zoo.cli import main
from sb3_symvd.zoo.errors import ZooConfigError, ZooRunError

if __name__ == "__main__":
    try:
        main()
    except (ZooConfigError, MissingExtraError) as error:
        print(f"sb3_symvd.zoo: error: {error}", file=sys.stderr)
        sys.exit(2)
    except ZooRunError as error:
        print(f"sb3_symvd.zoo: failed: {error}", file=sys.stderr)
        sys.exit(1)
