"""Hostile model descriptions and archives, refused before anything of their size is made; hostile
names escaped in the report; paths the system cannot take give an exit code, not a traceback.

Known answers: exit codes 2 (usage), 3 (FMU problem) and 5 (results folder) of the README's
"Exit codes"; the limits are the constants of casapeak.fmu.description and casapeak.fmu.archive.
"""

import time

import pytest

from casapeak.cli import main
from casapeak.exceptions import FMUArchiveError, ModelDescriptionError
from casapeak.fmu import description as D
from casapeak.fmu.archive import check_archive

try:
    from tests import fmu_factory
except ImportError:
    import fmu_factory

BODY = fmu_factory.MINIMAL_FMI3.format(t="{attack}").split("\n", 1)[1]  # without the XML declaration


def refusal(xml: bytes) -> str:
    with pytest.raises(ModelDescriptionError) as info:
        D.parse_model_description(xml)
    return "\n".join(info.value.problems)


def test_a_utf16_doctype_with_an_entity_is_refused_by_the_parser():
    text = ('<?xml version="1.0" encoding="UTF-16"?>\n<!DOCTYPE m [<!ENTITY e "lollollol">]>\n'
            + BODY.replace('modelName="m"', 'modelName="&e;"'))
    assert "DOCTYPE" in refusal(text.encode("utf-16"))


def test_a_doctype_after_4096_bytes_injects_no_attribute_default():
    # an ATTLIST default that would make every Float64 an output, after a 5000-byte comment
    text = ('<?xml version="1.0" encoding="UTF-8"?>\n<!--' + "x" * 5000 + '-->\n'
            '<!DOCTYPE fmiModelDescription [<!ATTLIST Float64 causality CDATA "output">]>\n' + BODY)
    assert "DOCTYPE" in refusal(text.encode())


def test_an_array_of_a_million_elements_is_refused_before_it_is_made():
    text = BODY.replace('<Float64 name="y" valueReference="3" causality="output"/>',
                        '<Float64 name="y" valueReference="3" causality="output"/>'
                        '<Float64 name="big" valueReference="4"><Dimension start="1000"/>'
                        '<Dimension start="1000000000"/></Float64>')
    t0 = time.perf_counter()
    problems = refusal(text.encode())
    assert time.perf_counter() - t0 < 1.0 and "MAX_ARRAY_ELEMENTS" in problems


def test_more_variables_than_the_limit_are_not_read(monkeypatch):
    monkeypatch.setattr(D, "MAX_VARIABLES", 2)
    assert "MAX_VARIABLES" in refusal(BODY.encode())


def test_deep_nesting_stops_the_parse(monkeypatch):
    deep = "<a>" * (D.MAX_XML_DEPTH + 1) + "</a>" * (D.MAX_XML_DEPTH + 1)
    assert "MAX_XML_DEPTH" in refusal(BODY.replace("<ModelStructure>", "<ModelStructure>" + deep).encode())
    monkeypatch.setattr(D, "MAX_XML_ELEMENTS", 5)
    assert "MAX_XML_ELEMENTS" in refusal(BODY.encode())


def test_the_huge_array_fmu_is_exit_3_naming_the_limit(tmp_path, capsys):
    path = fmu_factory.hostile_archive(tmp_path, "huge_array")
    assert main(["info", str(path)]) == 3
    assert "MAX_ARRAY_ELEMENTS" in capsys.readouterr().err


def test_many_small_entries_are_a_zip_bomb_too(tmp_path):
    with pytest.raises(FMUArchiveError, match="compression ratio") as info:
        check_archive(fmu_factory.hostile_archive(tmp_path, "small_bombs"))
    assert "zeros000.bin" in str(info.value) and "together" in str(info.value)


@pytest.mark.parametrize("fmt", ["html", "markdown"])
def test_bidi_and_control_characters_are_spelled_out_in_the_report(tmp_path, fmt):
    from casapeak.report.document import Report

    name = "x\u202egnp.exe\u2066\x1b[2J"
    rep = Report(f"axis {name}")
    rep.paragraph(f"the axis {name}")
    rep.table(["axis"], [[name]])
    text = rep.to_html() if fmt == "html" else rep.to_markdown()
    assert not any(ch in text for ch in "\u202e\u2066\x1b")
    assert "u202e" in text and "u2066" in text and "x1b" in text


def test_paths_the_system_cannot_take_are_exit_codes_not_tracebacks(tmp_path, capsys):
    long = str(tmp_path / ("a" * 100_000))
    cfg = tmp_path / "study.toml"
    cfg.write_text(f'[plant]\nfmu = "{long}.fmu"\n')
    for args, code in ((["info", long + ".fmu"], 2), (["design", long + ".toml"], 2), (["design", str(cfg)], 2),
                       (["report", long], 5)):
        assert main(args) == code, args
        err = capsys.readouterr().err
        assert "Traceback" not in err and "internal error" not in err and len(err) < 2000, args
