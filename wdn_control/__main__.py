"""``python -m wdn_control``."""

from wdn_control.cli import main

if __name__ == "__main__":
    main()
