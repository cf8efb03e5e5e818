"""``python -m wdn_control``."""

from wdn_control.cli.commands import main

if __name__ == "__main__":
    main()
