"""``python -m sb3_symvd.zoo train|optimize|enjoy ...`` (see :mod:`sb3_symvd.zoo.cli`)."""

import sys

from sb3_symvd.extras import MissingExtraError
from sb3_symvd.zoo.cli import main
from sb3_symvd.zoo.errors import ZooConfigError

if __name__ == "__main__":
    try:
        main()
    except (ZooConfigError, MissingExtraError) as error:
        sys.exit(f"sb3_symvd.zoo: error: {error}")
