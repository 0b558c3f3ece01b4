"""Archive and model-description checks of casapeak.fmu, run before any FMU code is loaded.

Known answers: each hostile or broken archive is built by tests/fmu_factory.py with exactly one
defect (or, for 'several_problems', seven listed defects), so the expected error type and the
words of the message follow from how the file was made.
"""

import hashlib
import os
import stat
import zipfile

import pytest

from casapeak.exceptions import CapabilityError, FMUArchiveError, ModelDescriptionError
from casapeak.fmu import check_archive, load_fmu
from casapeak.fmu.archive import extract_archive
from casapeak.fmu.description import parse_model_description

try:
    from tests import fmu_factory
except ImportError:  # tests/ on sys.path (pytest's default rootdir-less import mode)
    import fmu_factory


@pytest.fixture(scope="session")
def factory_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("fmu_factory")


@pytest.fixture(scope="session")
def casadi_fmu(factory_dir):
    return fmu_factory.cached(factory_dir, fmu_factory.build_casadi_twomass)


@pytest.fixture(scope="session")
def c_fmu(factory_dir):
    return fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass)


# kind -> (error type, words the message must contain); each is one way a file can be unusable
HOSTILE = {
    "not_zip": (FMUArchiveError, ["not a zip archive", "b'This'"]),
    "empty_file": (FMUArchiveError, ["not a zip archive"]),
    "traversal": (FMUArchiveError, ["../../evil.sh", "path traversal"]),
    "absolute": (FMUArchiveError, ["/tmp/casapeak_evil.txt", "absolute path"]),
    "symlink": (FMUArchiveError, ["resources/passwd", "symbolic link"]),
    "zip_bomb": (FMUArchiveError, ["resources/zeros.bin", "compression ratio", "zip bomb"]),
    "no_description": (FMUArchiveError, ["no modelDescription.xml"]),
    "nested_description": (FMUArchiveError, ["model/modelDescription.xml", "root"]),
    "no_binary": (FMUArchiveError, ["no binary for this platform", "x86_64-linux",
                                    "aarch64-darwin, x86_64-windows"]),
    "source_only": (FMUArchiveError, ["no binary for this platform", "source-only"]),
    "malformed_xml": (ModelDescriptionError, ["malformed XML", "mismatched tag"]),
    "fmi1": (ModelDescriptionError, ["fmiVersion is '1.0'", "'2.0' and '3.x'"]),
    "scheduled_only": (CapabilityError, ["ScheduledExecution", "scheduled execution", "ModelExchange and CoSimulation"]),
    "doctype": (ModelDescriptionError, ["DOCTYPE/ENTITY"]),
    "directory": (FMUArchiveError, ["not a regular file", "directory"]),
    "duplicate_entry": (FMUArchiveError, ["'modelDescription.xml' appears twice with different content", "duplicate entries"]),
    "backslash": (FMUArchiveError, ["evil.bat", "backslash"]),
}


@pytest.mark.parametrize("kind", sorted(HOSTILE))
def test_hostile_archive_is_refused_with_a_clear_message(tmp_path, kind):
    path = fmu_factory.hostile_archive(tmp_path, kind)
    error, words = HOSTILE[kind]
    with pytest.raises(error) as info:
        check_archive(path)
    message = str(info.value)
    assert str(path.name) in message  # names the FMU
    for word in words:
        assert word in message, (word, message)
    # the same refusal through load_fmu, before any worker is started
    with pytest.raises(error):
        load_fmu(path, isolated=True)


def test_hostile_archives_write_nothing_outside(tmp_path):
    # traversal/absolute entries must not have been written anywhere by the checks above
    for kind in ("traversal", "absolute"):
        with pytest.raises(FMUArchiveError):
            load_fmu(fmu_factory.hostile_archive(tmp_path / "in", kind), isolated=False)
    assert not (tmp_path / "evil.sh").exists() and not os.path.exists("/tmp/casapeak_evil.txt")


def test_missing_path():
    with pytest.raises(FMUArchiveError, match="does not exist"):
        check_archive("/nonexistent/plant.fmu")


def test_several_problems_reported_at_once(tmp_path):
    # SEVERAL_PROBLEMS_FMI3 was written with exactly these seven defects
    path = fmu_factory.hostile_archive(tmp_path, "several_problems")
    with pytest.raises(ModelDescriptionError) as info:
        check_archive(path)
    problems = info.value.problems
    expected = [
        "instantiationToken is missing",
        "valueReference 1 is also used by 'x'",
        "causality 'input' cannot have variability 'constant'",
        "causality 'parameter' needs variability 'fixed' or 'tunable'",
        "variable #5: attribute name is missing",
        "refers to valueReference 99",
        "'x', which has no derivative= attribute",
    ]
    assert len(problems) == len(expected), problems
    for word, problem in zip(expected, problems):
        assert word in problem
    assert all(p in str(info.value) for p in problems)


def test_fmi2_structure_indices_checked():
    # FMI 2.0 ModelStructure refers to 1-based indices: index 3 does not exist among 2 variables
    xml = b"""<?xml version="1.0"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{g}">
  <ModelExchange modelIdentifier="m"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output"><Real/></ScalarVariable>
    <ScalarVariable name="x" valueReference="1" causality="nonsense"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1" dependencies="3"/></Outputs></ModelStructure>
</fmiModelDescription>"""
    with pytest.raises(ModelDescriptionError) as info:
        parse_model_description(xml)
    text = "\n".join(info.value.problems)
    assert "name used twice" in text
    assert "causality 'nonsense'" in text
    assert "variable index 3, but there are 2 variables" in text


def test_size_limit_refuses_large_archive(c_fmu):
    size = sum(i.file_size for i in zipfile.ZipFile(c_fmu).infolist())
    with pytest.raises(FMUArchiveError, match=f"unpacks to {size} bytes, more than the limit of 1000 bytes"):
        check_archive(c_fmu, max_unpacked_bytes=1000)
    assert check_archive(c_fmu, max_unpacked_bytes=size).unpacked_bytes == size


def test_good_archives_report_what_they_contain(casadi_fmu, c_fmu):
    info3 = check_archive(casadi_fmu)
    # casadi 3.8 exports an FMI 3.0 ME FMU with directional derivatives, for x86_64-linux
    assert info3.fmi_version == "3.0" and info3.kinds == {"ModelExchange"}
    assert info3.platforms == ("x86_64-linux",)
    assert info3.description.directional_derivatives == {"ModelExchange": True}
    assert info3.sha256 == hashlib.sha256(casadi_fmu.read_bytes()).hexdigest()
    assert [s.state.name for s in info3.description.states] == ["x1", "v1", "x2", "v2"]
    info2 = check_archive(c_fmu)
    assert info2.fmi_version == "2.0" and info2.kinds == {"ModelExchange", "CoSimulation"}
    assert info2.platforms == ("linux64",)
    assert info2.binaries["ModelExchange"] == "binaries/linux64/twomass2.so"


def test_fmpy_misreads_the_fmi3_directional_derivative_flag(casadi_fmu):
    # fmpy reads the FMI 2 attribute name and reports False for FMI 3;
    # casapeak reads the XML itself. If fmpy ever fixes this, the first assert tells us.
    import warnings

    from fmpy import read_model_description

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        md = read_model_description(str(casadi_fmu), validate=False)
    assert md.modelExchange.providesDirectionalDerivative is False
    assert 'providesDirectionalDerivatives="true"' in zipfile.ZipFile(casadi_fmu).read("modelDescription.xml").decode()
    with load_fmu(casadi_fmu, isolated=False) as model:
        assert model.provides_directional_derivatives is True


def test_extraction_is_private_and_removed(c_fmu):
    info = check_archive(c_fmu)
    root = extract_archive(info)
    try:
        assert stat.S_IMODE(os.stat(root).st_mode) == 0o700
        assert (root / "binaries/linux64/twomass2.so").is_file()
    finally:
        import shutil

        shutil.rmtree(root)
    model = load_fmu(c_fmu, isolated=False)
    folder = model._session._dir
    assert folder.is_dir()
    model.close()
    assert not folder.exists()


def test_archive_changed_after_check_is_refused(tmp_path, c_fmu):
    copy = tmp_path / "copy.fmu"
    copy.write_bytes(c_fmu.read_bytes())
    info = check_archive(copy)
    with zipfile.ZipFile(copy, "a") as zf:
        zf.writestr("resources/extra.txt", "changed")
    with pytest.raises(FMUArchiveError, match="changed after it was checked"):
        extract_archive(info)


def test_library_constructor_crash_does_not_run_in_check(factory_dir):
    # check_archive must not load code: an FMU whose library segfaults when dlopen'ed passes the
    # archive checks; loading it isolated then ends only the worker.
    from casapeak.exceptions import FMUCrashError

    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="ctor_segv",
                              fail_site="load", fail_kind="segfault")
    assert check_archive(path).kinds == {"ModelExchange", "CoSimulation"}
    with pytest.raises(FMUCrashError, match="SIGSEGV"):
        load_fmu(path, isolated=True, timeout_s=20)


def test_fmi2_binary_for_another_platform_only(factory_dir):
    # the Linux library packed under binaries/win64/: FMI 2.0 names its folders linux64/win64/darwin64
    path = fmu_factory.cached(factory_dir, fmu_factory.build_c_twomass, name="winonly", platform_folder="win64")
    with pytest.raises(FMUArchiveError) as info:
        check_archive(path)
    text = str(info.value)
    assert "no binary for this platform (linux64)" in text
    assert "binaries/linux64/winonly.so" in text and "Platforms in the archive: win64" in text
