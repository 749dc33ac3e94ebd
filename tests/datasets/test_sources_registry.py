"""`SOURCES` and the `convert` commands come from the source modules themselves (one file adds a
source): what makes a module a source, and that the commands' help is the class docstring."""

from __future__ import annotations

import pytest

from innon import cli
from innon.datasets.sources import SOURCES, source_entries
from innon.datasets.sources._registry import scan

SOURCE = '''"""A source."""

import numpy as np


class {cls}:
    """{doc}"""

    name = "{name}"
    fps: float = 30.0

    def items(self, src):
        return []
'''


def test_a_source_module_is_found_without_importing_it(tmp_path):
    (tmp_path / "mine.py").write_text(SOURCE.format(cls="MineSource", doc="Convert mine.", name="mine"))
    (tmp_path / "helpers.py").write_text("class Helper:\n    x = 1\n\n\ndef f():\n    name = 'no'\n")
    (tmp_path / "_private.py").write_text(SOURCE.format(cls="P", doc="d", name="private"))
    # a module that could not even be imported here: only its class heads are read
    (tmp_path / "other.py").write_text(
        "import not_a_module_anywhere\n\n\n@decorated\nclass OtherSource(Base):\n"
        '    """Convert other\n\n    recordings."""\n\n    name = "other"\n\n    @property\n'
        "    def x(self):\n        return 1\n"
    )
    # a class statement over several lines, a method first: the whole module is parsed
    (tmp_path / "wide.py").write_text(
        'class WideSource(\n    object,\n):\n    """Convert wide."""\n\n    name = "wide"\n'
        "\n\nclass First:\n    def f(self):\n        pass\n"
    )
    found = scan(tmp_path, "pkg")
    assert list(found) == ["mine", "other", "wide"]
    assert found["wide"].help == "Convert wide."
    assert (found["mine"].module, found["mine"].cls, found["mine"].help) == (
        "pkg.mine",
        "MineSource",
        "Convert mine.",
    )
    assert found["other"].help == "Convert other\n\nrecordings."


@pytest.mark.parametrize(
    "files, message",
    [
        ({"a.py": 'class A:\n    name = "a"\n'}, "A needs a docstring"),
        (
            {
                "a.py": SOURCE.format(cls="A", doc="d", name="x"),
                "b.py": SOURCE.format(cls="B", doc="d", name="x"),
            },
            "'x' is also declared in pkg.a",
        ),
        (
            {"a.py": SOURCE.format(cls="A", doc="d", name="a") + SOURCE.format(cls="B", doc="d", name="b")},
            "more than one source class",
        ),
    ],
)
def test_a_malformed_source_module_is_refused(tmp_path, files, message):
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(TypeError, match=message):
        scan(tmp_path, "pkg")


def test_every_source_has_its_convert_command_with_its_docstring_as_help():
    # the built-in ones at least: a new module is one more (docs/ARCHITECTURE.md, "A dataset source")
    assert {"actionnet", "aria", "egodex", "ph2d", "visionpro"} <= set(SOURCES)
    cli.build_parser()  # registers the commands
    for name, entry in source_entries().items():
        cls = SOURCES[name]
        assert (cls.__name__, cls.name, cls.__doc__) == (entry.cls, name, entry.help)
        cmd = cli._COMMANDS[("convert", name)]
        assert cmd.source == name and cmd.__doc__ == entry.help
