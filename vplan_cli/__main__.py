"""``python -m vplan_cli``."""

from vplan_cli.cli.main import main

if __name__ == "__main__":
    main()
