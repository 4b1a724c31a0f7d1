"""Rewrite the generated parts of the docs from the program's own schema.

    python docs/regenerate.py
"""

import pathlib

from teledelay.scenario import describe_keys

DOCS = pathlib.Path(__file__).resolve().parent
MARK = "(`teledelay.scenario.describe_keys()`); a test keeps the two in step.\n\n"


def main():
    path = DOCS / "scenarios.md"
    text = path.read_text()
    head = text[: text.index(MARK) + len(MARK)]
    path.write_text(head + describe_keys())


if __name__ == "__main__":
    main()
