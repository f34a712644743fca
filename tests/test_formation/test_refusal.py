"""formation.refusal: the one-line refusal and the extras' import guard."""

import sys

import pytest

from formation.refusal import MissingExtra, refuse, require


def test_refuse_writes_one_line_and_returns_2(capsys):
    assert refuse("s.toml: gains.k1:\n  must be > 0") == 2
    assert capsys.readouterr().err == "formation-sim: s.toml: gains.k1: must be > 0\n"


def test_a_missing_module_or_package_above_it_is_a_missing_extra():
    with pytest.raises(MissingExtra, match=r"pip install 'formation-tf\[ros\]'"):
        require("no_such_package_here.sub", "ros", "--bag")


def test_an_installed_extra_broken_inside_is_not_reported_as_missing(tmp_path, monkeypatch):
    """The extra imports, but one of its own dependencies is missing: its ImportError, as
    raised, not a pip line that would not help."""
    (tmp_path / "half_installed_extra.py").write_text("import a_dependency_that_is_gone\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ImportError) as info:
        require("half_installed_extra", "sweep", "formation-sim sweep")
    assert not isinstance(info.value, MissingExtra)
    assert info.value.name == "a_dependency_that_is_gone"
    sys.modules.pop("half_installed_extra", None)
