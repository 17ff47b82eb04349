"""The suite's own order (tests/conftest.py): the files it hands out first and last are files the
suite has, so that a renamed or split file is not silently left to run in collection order."""

import ast
import pathlib

TESTS = pathlib.Path(__file__).resolve().parent


def named_files(variable: str) -> tuple:
    tree = ast.parse((TESTS / "conftest.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and [t.id for t in node.targets if isinstance(t, ast.Name)] == [variable]:
            return ast.literal_eval(node.value)
    raise AssertionError(f"tests/conftest.py has no {variable}")


def test_the_files_handed_out_first_and_last_are_the_suites():
    first, last = named_files("LONGEST_FIRST"), named_files("LAST")
    names = [*first, *last]
    assert len(first) > 1 and len(set(names)) == len(names), names
    missing = [name for name in names if not (TESTS / name).is_file()]
    assert not missing, f"tests/conftest.py orders files the suite does not have: {missing}"
