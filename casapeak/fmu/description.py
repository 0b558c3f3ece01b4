"""Read and validate an FMU's ``modelDescription.xml`` (FMI 2.0 and 3.0).

casapeak reads the model description itself rather than with fmpy's ``read_model_description``,
for reasons measured with fmpy 0.3.32 on the FMUs of ``tests/conformance_fmus.py``:

* the FMI 3 flag ``providesDirectionalDerivatives`` comes back False for every FMI 3 FMU that
  declares it true (fmpy reads it under its FMI 2 name, ``providesDirectionalDerivative``);
* a declared type's unit and nominal are not passed on: ``inertia1.phi`` of type
  ``Modelica.SIunits.Angle`` (unit rad, nominal 1e-3) has ``unit`` and ``nominal`` None, so the
  finite-difference step and ``casapeak info`` would lose them;
* its validation stops at the XML schema: of the seven problems of
  ``tests/fmu_factory.SEVERAL_PROBLEMS_FMI3`` it reports two, where every problem is to be
  reported at once, before any native code is loaded.

fmpy's reader does handle FMI 3 arrays (``shape``) and Float32 types; the patches it would need
(the flag, declared-type inheritance, element-wise arrays, the full problem list) add up to more
than this reader.

Index conventions (they differ between the versions and are the usual source of confusion):
in FMI 2.0 the ``ModelStructure`` refers to variables by their 1-based *index* in
``ModelVariables`` (``index``, ``dependencies``, ``derivative``); in FMI 3.0 it refers to them
by *value reference*. :class:`ModelDescription` resolves both to variable objects.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field

from casapeak.exceptions import CapabilityError, ModelDescriptionError

__all__ = ["FMI3_TYPES", "FMI2_TYPES", "REAL_TYPES", "CAUSALITIES", "VARIABILITIES", "INITIALS", "KINDS",
           "SUPPORTED_KINDS", "MAX_DESCRIPTION_BYTES", "MAX_XML_ELEMENTS", "MAX_XML_DEPTH", "MAX_VARIABLES",
           "MAX_ARRAY_ELEMENTS", "VariableInfo", "StateInfo", "OutputInfo",
           "ModelDescription", "parse_model_description"]

#: FMI 3.0 variable element names (the FMI 2.0 equivalents are children of ScalarVariable).
FMI3_TYPES = (
    "Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64",
    "UInt64", "Boolean", "String", "Binary", "Enumeration", "Clock",
)
FMI2_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
REAL_TYPES = ("Real", "Float64", "Float32")

CAUSALITIES = {
    "2.0": ("parameter", "calculatedParameter", "input", "output", "local", "independent"),
    "3.0": ("parameter", "calculatedParameter", "input", "output", "local", "independent",
            "structuralParameter"),
}
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
INITIALS = ("exact", "approx", "calculated")
KINDS = ("ModelExchange", "CoSimulation", "ScheduledExecution")
SUPPORTED_KINDS = ("ModelExchange", "CoSimulation")

#: Size limit of the XML text itself (bytes); a description larger than this is not read.
MAX_DESCRIPTION_BYTES = 64 * 1024 * 1024
#: Most XML elements a description may have; the parse stops past it (each variable is 1-3).
MAX_XML_ELEMENTS = 1_000_000
#: Deepest nesting of XML elements (an FMI description nests about 5 levels).
MAX_XML_DEPTH = 32
#: Most variables a description may declare, each element of an FMI 3 array counted (the
#: stage FMU has under 100); checked before any of them is made.
MAX_VARIABLES = 200_000
#: Most elements of one FMI 3 array (the product of its dimensions), checked dimension by dimension.
MAX_ARRAY_ELEMENTS = 100_000


# The numpydoc layout of a record class; its fields are the model description's own.
@dataclass(frozen=True)
class VariableInfo:
    """One scalar variable of an FMU, as its model description declares it.

    Attributes
    ----------
    name : str
    causality : str
        FMI causality (``'input'``, ``'output'``, ``'parameter'``, ``'local'``, ...).
    variability : str
        FMI variability (``'continuous'``, ``'tunable'``, ``'fixed'``, ...).
    unit : str or None
        Unit name as declared (e.g. ``'m'``, ``'N'``); None where the FMU declares none.
    start : float, int, bool, str or None
        Declared start value; None where there is none (e.g. ``initial="calculated"``).
    nominal : float or None
        Declared nominal value of a real variable (None where not declared; FMI default 1).
    description : str or None
    value_reference : int
    type_name : str
        FMI type (``'Real'`` in FMI 2.0, ``'Float64'`` etc. in FMI 3.0).
    initial : str or None
        Declared ``initial`` attribute.
    declared_type : str or None
        Name of the type definition the variable uses (``declaredType``); its unit and nominal
        are the variable's where the variable declares none itself.
    array_name : str or None
        For one element of an FMI 3 array variable: the array's name (``name`` is then
        ``'<array>[i]'`` or ``'<array>[i,j]'``, 1-based, row-major as FMI 3 serialises arrays).
    element : int
        Flat 0-based position of the element in its array (0 for a scalar).
    array_size : int
        Number of elements of the array the variable belongs to (1 for a scalar).
    clocked : bool
        True where the variable is governed by FMI 3 clocks (``clocks=`` attribute) or is a clock.
    """

    name: str
    causality: str
    variability: str
    unit: str | None
    start: object
    nominal: float | None
    description: str | None
    value_reference: int
    type_name: str = "Real"
    initial: str | None = None
    declared_type: str | None = None
    array_name: str | None = None
    element: int = 0
    array_size: int = 1
    clocked: bool = False

    @property
    def is_real(self) -> bool:
        """True for FMI 2 ``Real`` and FMI 3 ``Float64`` / ``Float32`` variables."""
        return self.type_name in REAL_TYPES

    @property
    def is_float32(self) -> bool:
        """True for FMI 3 ``Float32`` variables (single precision on the FMU's side)."""
        return self.type_name == "Float32"

    @property
    def is_continuous_real(self) -> bool:
        """A real variable of variability 'continuous' that no clock governs: what a
        linearisation in continuous-time mode may use as an input or output."""
        return self.is_real and self.variability == "continuous" and not self.clocked

    @property
    def key(self) -> tuple[int, int]:
        """(value reference, element): identifies the value itself (aliases share it)."""
        return (self.value_reference, self.element)

    def channel_problem(self) -> str | None:
        """Why this variable cannot be an input or output of a linear model (None if it can)."""
        if self.clocked:
            return ("it is governed by FMI 3 clocks (clocked variables change only at clock ticks; "
                    "clocks are not supported for linearisation)")
        discrete = ("a discrete variable changes only at events: FMI forbids setting discrete inputs in "
                    "continuous-time mode, and a discrete output has no derivative there")
        if not self.is_real:
            return (f"it is of type {self.type_name} (variability {self.variability!r}); only continuous real "
                    f"variables (Real, Float64, Float32) can be linearised, and {discrete}")
        if self.variability != "continuous":
            return f"its variability is {self.variability!r}; {discrete}"
        return None


@dataclass(frozen=True)
class StateInfo:
    """A continuous state and its derivative, in the FMU's state-vector order.

    Attributes
    ----------
    state : VariableInfo
        The state variable (the one the derivative's ``derivative`` attribute names).
    derivative : VariableInfo
        Its derivative, as listed in ``ModelStructure``.
    dependencies : tuple of VariableInfo or None
        What the derivative depends on (None: everything, as for an output).
    """

    state: VariableInfo
    derivative: VariableInfo
    dependencies: tuple[VariableInfo, ...] | None = None


# The numpydoc layout of a record class, as StateInfo's above; its fields are its own.
@dataclass(frozen=True)
class OutputInfo:
    """An output listed in ``ModelStructure``.

    Attributes
    ----------
    variable : VariableInfo
        The output variable.
    dependencies : tuple of VariableInfo or None
        None where the attribute is absent (depends on everything, per the standard), a tuple
        of variables where it is present (empty: declared to depend on nothing, which some
        exporters write for outputs that are states).
    """

    variable: VariableInfo
    dependencies: tuple[VariableInfo, ...] | None


@dataclass(frozen=True)
class ModelDescription:
    """The parts of a model description casapeak uses, validated.

    Attributes
    ----------
    fmi_version : str
        ``'2.0'`` or ``'3.0'`` (any FMI 3.x).
    model_name : str
        The ``modelName`` attribute.
    guid : str
        FMI 2 ``guid``, FMI 3 ``instantiationToken``.
    model_identifiers : dict of str to str
        Kind -> ``modelIdentifier``, for the kinds the FMU declares (``'ModelExchange'``,
        ``'CoSimulation'``).
    directional_derivatives : dict of str to bool
        Kind -> whether that kind provides directional derivatives (read with the version's name).
    variables : tuple of VariableInfo
        Every variable, one per element of an FMI 3 array, in declaration order.
    states : tuple of StateInfo
        The continuous states, in the FMU's state-vector order.
    outputs : tuple of OutputInfo
        The outputs listed in ``ModelStructure``, in its order.
    default_experiment : dict of str to float
        Default experiment attributes, if any (startTime, stopTime, tolerance, stepSize), s.
    event_indicators : int
        Number of event indicators (FMI 2 attribute; FMI 3 ``<EventIndicator>`` elements).
    needs_completed_integrator_step : bool
        Model Exchange: must fmiCompletedIntegratorStep be called (FMI 2: unless
        completedIntegratorStepNotNeeded; FMI 3: needsCompletedIntegratorStep).
    """

    fmi_version: str
    model_name: str
    guid: str
    model_identifiers: dict[str, str]
    directional_derivatives: dict[str, bool]
    variables: tuple[VariableInfo, ...]
    states: tuple[StateInfo, ...]
    outputs: tuple[OutputInfo, ...]
    default_experiment: dict[str, float] = field(default_factory=dict)
    event_indicators: int = 0
    needs_completed_integrator_step: bool = False

    @property
    def kinds(self) -> frozenset[str]:
        return frozenset(self.model_identifiers)

    def by_name(self) -> dict[str, VariableInfo]:
        return {v.name: v for v in self.variables}

    def elements(self, value_reference: int, type_name: str) -> list[VariableInfo]:
        """Every element of the FMI 3 array variable with this value reference and type, in order
        (for a scalar: the variable and, in FMI 2, its aliases).

        Parameters
        ----------
        value_reference : int
            The variable's value reference.
        type_name : str
            Its FMI type (``'Real'``, ``'Float64'``, ...): FMI 2 aliases share a value
            reference only within one type.
        """
        return [v for v in self.variables if v.value_reference == value_reference
                and v.type_name == type_name and (v.array_name is not None or v.element == 0)]


def _as_float(text: str | None) -> float | None:
    if text is None:
        return None
    return float(text)


def _parse_start(type_name: str, text: str | None):
    if text is None:
        return None
    if type_name in REAL_TYPES:
        return float(text)
    if type_name in ("Integer", "Enumeration") or type_name.startswith(("Int", "UInt")):
        return int(text)
    if type_name == "Boolean":
        return text.strip() in ("true", "1")
    return text


def _reference_list(text: str | None, what: str, problems: list[str]) -> list[int] | None:
    if text is None:
        return None
    out = []
    for token in text.split():
        try:
            out.append(int(token))
        except ValueError:
            problems.append(f"{what}: {token!r} is not an integer")
    return out



def _type_definitions(root, version: str, problems: list[str]) -> dict[str, dict]:
    """name -> attributes of each type definition, with its type family under ``'_type'``.

    FMI 2.0 writes ``<SimpleType name=..><Real unit=.. nominal=../></SimpleType>``, FMI 3.0
    ``<Float64Type name=.. unit=.. nominal=../>``; the family is ``'Real'`` / ``'Float64'`` etc.
    """
    out: dict[str, dict] = {}
    td = root.find("TypeDefinitions")
    if td is None:
        return out
    for el in td:
        if version == "2.0":
            typed = [c for c in el if c.tag in FMI2_TYPES]
            if el.tag != "SimpleType" or len(typed) != 1:
                problems.append(f"TypeDefinitions: <{el.tag} name={el.get('name')!r}> is not a SimpleType "
                                f"with one of {', '.join(FMI2_TYPES)}")
                continue
            attrs, family = dict(typed[0].attrib), typed[0].tag
        else:
            family = el.tag[:-4] if el.tag.endswith("Type") else el.tag
            if family not in FMI3_TYPES:
                problems.append(f"TypeDefinitions: unknown element <{el.tag}>")
                continue
            attrs = dict(el.attrib)
        name = el.get("name")
        if not name:
            problems.append(f"TypeDefinitions: a <{el.tag}> has no name")
            continue
        if name in out:
            problems.append(f"TypeDefinitions: type {name!r} is defined twice")
        attrs.pop("name", None)
        out[name] = dict(attrs, _type=family)
    return out


class _LimitedParser:
    """expat, with no DTD processing at all, building an ElementTree while it counts.

    The parser itself refuses: a document type declaration ends the parse as it starts (before
    any of its internal subset is read: no entity is declared, no ATTLIST default applies), so do
    an entity declaration, an external entity and a reference to an undeclared entity; parameter
    entities are never parsed. expat reads the encoding from the byte order mark and the XML
    declaration, so UTF-16 or a DOCTYPE after any number of bytes is refused alike. Elements and
    nesting are counted as they are opened, and the parse stops at :data:`MAX_XML_ELEMENTS` or
    :data:`MAX_XML_DEPTH`, before the tree holds more.
    """

    def __init__(self, headline: str):
        self.headline = headline
        self.builder = ET.TreeBuilder()
        self.elements = 0
        self.depth = 0
        self.refusal: str | None = None

    def _refuse(self, text: str):
        self.refusal = text
        raise _Refused

    def _doctype(self, *_):
        self._refuse("it contains a DOCTYPE/ENTITY declaration; FMI model descriptions have none and DTDs "
                     "are not processed (no entity is expanded, no attribute default applied)")

    def _start(self, tag, attrs):
        self.elements += 1
        self.depth += 1
        if self.elements > MAX_XML_ELEMENTS:
            self._refuse(f"it has more than {MAX_XML_ELEMENTS} XML elements (the limit MAX_XML_ELEMENTS); "
                         f"it was not read beyond that")
        if self.depth > MAX_XML_DEPTH:
            self._refuse(f"its elements nest deeper than {MAX_XML_DEPTH} levels (the limit MAX_XML_DEPTH); "
                         f"an FMI description nests about 5")
        self.builder.start(tag, attrs)

    def _end(self, tag):
        self.depth -= 1
        self.builder.end(tag)

    def parse(self, xml_bytes: bytes) -> ET.Element:
        from xml.parsers import expat

        parser = expat.ParserCreate()
        parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
        parser.StartDoctypeDeclHandler = self._doctype
        parser.EntityDeclHandler = self._doctype
        parser.UnparsedEntityDeclHandler = self._doctype
        parser.ExternalEntityRefHandler = self._doctype
        parser.SkippedEntityHandler = self._doctype
        parser.StartElementHandler = self._start
        parser.EndElementHandler = self._end
        parser.CharacterDataHandler = self.builder.data
        parser.buffer_text = True
        try:
            parser.Parse(xml_bytes, True)
        except _Refused:
            raise ModelDescriptionError(self.headline, [self.refusal]) from None
        except expat.ExpatError as exc:
            raise ModelDescriptionError(self.headline, [f"malformed XML: {exc}"]) from None
        return self.builder.close()


class _Refused(Exception):
    """Raised in an expat handler to end the parse; :class:`_LimitedParser` says why."""


def _array_shape(el, label: str, structural_sizes: dict[int, int], problems: list[str]) -> tuple[int, ...]:
    """Shape of an FMI 3 array variable from its ``<Dimension>`` children (() for a scalar)."""
    shape = []
    for d in el.findall("Dimension"):
        if d.get("start") is not None:
            try:
                n = int(d.get("start"))
            except ValueError:
                problems.append(f"{label}: Dimension start {d.get('start')!r} is not an integer")
                return ()
        elif d.get("valueReference") is not None:
            try:
                n = structural_sizes[int(d.get("valueReference"))]
            except (ValueError, KeyError):
                problems.append(f"{label}: Dimension valueReference {d.get('valueReference')!r} is not a "
                                f"structural parameter with an integer start value")
                return ()
        else:
            problems.append(f"{label}: a <Dimension> needs start or valueReference")
            return ()
        if n < 0:
            problems.append(f"{label}: Dimension of size {n}; sizes are >= 0")
            return ()
        shape.append(n)
        if math.prod(shape) > MAX_ARRAY_ELEMENTS:  # checked before anything of that size exists
            problems.append(f"{label}: an array of {' x '.join(map(str, shape))} elements so far, more than the "
                            f"limit of {MAX_ARRAY_ELEMENTS} (MAX_ARRAY_ELEMENTS); read as a scalar")
            return ()
    return tuple(shape)


def _element_name(name: str, shape: tuple[int, ...], flat: int) -> str:
    """``'A[i,j]'`` (1-based, row-major) for the flat element ``flat`` of array ``name``."""
    index = []
    for n in reversed(shape):
        index.append(flat % n + 1)
        flat //= n
    return f"{name}[{','.join(str(i) for i in reversed(index))}]"


def _parse_starts(type_name: str, text: str | None, size: int, is_array: bool, label: str,
                  problems: list[str]) -> list:
    """Start values per element (None where there is none)."""
    if text is None:
        return [None] * size
    if type_name in ("String", "Binary"):
        return [text] * size
    tokens = text.split() if is_array else [text]
    if is_array and len(tokens) not in (1, size):
        problems.append(f"{label}: start has {len(tokens)} values for {size} array elements")
        return [None] * size
    try:
        values = [_parse_start(type_name, t) for t in tokens]
    except ValueError:
        problems.append(f"{label}: start {text!r} is not a valid {type_name}")
        return [None] * size
    if type_name in REAL_TYPES and not all(math.isfinite(v) for v in values):
        problems.append(f"{label}: start {text!r} is not finite")
    return values * size if len(values) == 1 else values


def parse_model_description(xml_bytes: bytes, source: str = "modelDescription.xml") -> ModelDescription:
    """Parse and validate a model description, reporting every problem at once.

    The steps run in the order the description is read: the XML itself (:func:`_xml_root`), the
    FMI version, the model's identity, its interfaces, the default experiment, the type
    definitions, the variables, and the model structure that refers to them; each step appends
    its problems, and all of them are raised together.

    Parameters
    ----------
    xml_bytes : bytes
        The content of ``modelDescription.xml``.
    source : str
        Name used in messages (usually ``'<fmu path>: modelDescription.xml'``).

    Returns
    -------
    ModelDescription

    Raises
    ------
    ModelDescriptionError
        With ``.problems`` listing each problem found (malformed XML, missing or bad required
        attributes, duplicate names or value references, invalid causality/variability
        combinations, ``ModelStructure`` references to variables that do not exist, ...).
    CapabilityError
        For a valid description that uses only features casapeak does not support (an FMU
        declaring only scheduled execution).
    """
    headline = f"{source} is not a valid FMI 2.0/3.0 model description"
    root = _xml_root(xml_bytes, headline)
    version = _fmi_version(root, headline)
    problems: list[str] = []
    unsupported: list[str] = []  # valid FMI, but a feature casapeak does not support
    model_name, guid = _model_identity(root, version, problems)
    interfaces = _interfaces(root, version, problems, unsupported)
    experiment = _default_experiment(root, problems)
    type_defs = _type_definitions(root, version, problems)
    variables, derivative_refs, empty_arrays = _model_variables(root, version, type_defs, problems)
    resolve = _reference_resolver(variables, version, empty_arrays, problems)
    derivative_of = _derivative_states(derivative_refs, resolve, problems)
    states, outputs = _model_structure(root, version, variables, resolve, derivative_of, problems)
    if problems:
        raise ModelDescriptionError(headline, problems)
    if unsupported:
        raise CapabilityError(f"{source} is a valid FMI {version} model description, but uses features "
                              f"casapeak does not support:\n" + "\n".join(f"  - {u}" for u in unsupported))
    return ModelDescription(
        fmi_version=version, model_name=model_name, guid=guid,
        model_identifiers=interfaces.model_identifiers, directional_derivatives=interfaces.directional_derivatives,
        variables=tuple(variables), states=tuple(states), outputs=tuple(outputs),
        default_experiment=experiment, event_indicators=_event_indicators(root, version),
        needs_completed_integrator_step=interfaces.needs_completed_integrator_step,
    )


# --- the steps of parse_model_description, in the order it runs them -----------------------------
# They share these arguments, by name: ``root``, the <fmiModelDescription> element; ``version``,
# '2.0' or '3.0'; ``headline``, the first line of a ModelDescriptionError; ``label``, how messages
# name a variable; ``problems``, the list each step appends what it finds wrong to.
def _xml_root(xml_bytes: bytes, headline: str) -> ET.Element:
    """The ``<fmiModelDescription>`` element of the XML text, read safely.

    Parameters
    ----------
    xml_bytes : bytes
        The content of ``modelDescription.xml``, at most :data:`MAX_DESCRIPTION_BYTES` long.

    Raises
    ------
    ModelDescriptionError
        For a text too long, a DTD or entity declaration, more elements or deeper nesting than
        :data:`MAX_XML_ELEMENTS` / :data:`MAX_XML_DEPTH`, malformed XML or another root element:
        nothing else can be read then, so this problem comes alone.
    """
    if len(xml_bytes) > MAX_DESCRIPTION_BYTES:
        raise ModelDescriptionError(headline, [
            f"it is {len(xml_bytes)} bytes long; at most {MAX_DESCRIPTION_BYTES} are read"])
    root = _LimitedParser(headline).parse(xml_bytes)
    if root.tag != "fmiModelDescription":
        raise ModelDescriptionError(headline, [
            f"root element is <{root.tag}>, expected <fmiModelDescription>"])
    return root


def _fmi_version(root: ET.Element, headline: str) -> str:
    """``'2.0'`` or ``'3.0'`` (any ``3.x``) from the ``fmiVersion`` attribute.

    Raises
    ------
    ModelDescriptionError
        Without the attribute or for another version: the rest is read by the version's rules,
        so this problem comes alone.
    """
    raw_version = root.get("fmiVersion")
    if raw_version is None:
        raise ModelDescriptionError(headline, ["attribute fmiVersion is missing on <fmiModelDescription>"])
    if raw_version == "2.0":
        return "2.0"
    if raw_version.startswith("3."):
        return "3.0"
    raise ModelDescriptionError(headline, [
        f"fmiVersion is {raw_version!r}; casapeak supports '2.0' and '3.x'"])


def _model_identity(root: ET.Element, version: str, problems: list[str]) -> tuple[str | None, str | None]:
    """``(modelName, guid)``; the guid is FMI 3's ``instantiationToken``.

    Parameters
    ----------
    problems : list of str
        Each missing attribute is appended here.
    """
    model_name = root.get("modelName")
    if not model_name:
        problems.append("attribute modelName is missing on <fmiModelDescription>")
    guid_attr = "guid" if version == "2.0" else "instantiationToken"
    guid = root.get(guid_attr)
    if not guid:
        problems.append(f"attribute {guid_attr} is missing on <fmiModelDescription> (required in FMI {version})")
    return model_name, guid


@dataclass(frozen=True)
class _Interfaces:
    """What the ``<ModelExchange>`` / ``<CoSimulation>`` elements declare (see ModelDescription)."""

    model_identifiers: dict[str, str]
    directional_derivatives: dict[str, bool]
    needs_completed_integrator_step: bool


def _interfaces(root: ET.Element, version: str, problems: list[str], unsupported: list[str]) -> _Interfaces:
    """The interfaces (kinds) the FMU declares: model identifiers and capability flags.

    Parameters
    ----------
    version : str
        ``'2.0'`` or ``'3.0'``; the flags' names differ between the versions.
    problems : list of str
        A kind without a plain-file-name ``modelIdentifier``, or no kind at all, is appended here.
    unsupported : list of str
        A description declaring only scheduled execution is appended here.
    """
    model_identifiers: dict[str, str] = {}
    dd: dict[str, bool] = {}
    completed_step = False
    dd_attr = "providesDirectionalDerivative" if version == "2.0" else "providesDirectionalDerivatives"
    declared_kinds = []
    for kind in KINDS:
        el = root.find(kind)
        if el is None:
            continue
        declared_kinds.append(kind)
        if kind not in SUPPORTED_KINDS:
            continue
        ident = el.get("modelIdentifier")
        if not ident:
            problems.append(f"<{kind}> has no modelIdentifier")
            continue
        if "/" in ident or "\\" in ident or ident in (".", ".."):
            problems.append(f"<{kind}> modelIdentifier {ident!r} is not a plain file name")
            continue
        model_identifiers[kind] = ident
        dd[kind] = el.get(dd_attr, "false").strip() in ("true", "1")
        if kind == "ModelExchange":
            flag = (el.get("completedIntegratorStepNotNeeded", "false").strip() not in ("true", "1")
                    if version == "2.0" else el.get("needsCompletedIntegratorStep", "false").strip() in ("true", "1"))
            completed_step = flag
    if not declared_kinds:
        problems.append("declares neither <ModelExchange> nor <CoSimulation>")
    elif not model_identifiers and not any(f"<{k}>" in p for p in problems for k in SUPPORTED_KINDS):
        unsupported.append(f"it declares only {', '.join(declared_kinds)} (scheduled execution); casapeak "
                           f"supports {' and '.join(SUPPORTED_KINDS)}")
    return _Interfaces(model_identifiers, dd, completed_step)


def _default_experiment(root: ET.Element, problems: list[str]) -> dict[str, float]:
    """The ``<DefaultExperiment>`` attributes present (startTime, stopTime, tolerance, stepSize; s).

    Parameters
    ----------
    problems : list of str
        Each attribute that is not a number is appended here.
    """
    experiment = {}
    de = root.find("DefaultExperiment")
    if de is not None:
        for key in ("startTime", "stopTime", "tolerance", "stepSize"):
            if de.get(key) is not None:
                try:
                    experiment[key] = float(de.get(key))
                except ValueError:
                    problems.append(f"DefaultExperiment {key}={de.get(key)!r} is not a number")
    return experiment


def _model_variables(root: ET.Element, version: str, type_defs: dict[str, dict], problems: list[str]
                     ) -> tuple[list[VariableInfo], list[tuple[list[VariableInfo], str]], set[int]]:
    """Every variable of ``<ModelVariables>``, one :class:`VariableInfo` per array element.

    Parameters
    ----------
    type_defs : dict
        The type definitions (:func:`_type_definitions`) that lend unit and nominal.
    problems : list of str
        Each problem of each variable is appended here.

    Returns
    -------
    variables : list of VariableInfo
        In declaration order.
    derivative_refs : list of (list of VariableInfo, str)
        The elements of each variable with a ``derivative`` attribute, and the attribute's text.
    empty_arrays : set of int
        Value references of FMI 3 arrays with no element (a structural size of 0).
    """
    mv = root.find("ModelVariables")
    if mv is None:
        problems.append("<ModelVariables> is missing")
        elements = []
    else:
        elements = list(mv)
    reader = _VariableReader(version, type_defs, _structural_sizes(elements, version), problems)
    variables: list[VariableInfo] = []
    derivative_refs: list[tuple[list[VariableInfo], str]] = []  # (derivative elements, raw reference)
    empty_arrays: set[int] = set()
    if len(elements) > MAX_VARIABLES:
        problems.append(f"<ModelVariables> lists {len(elements)} variables, more than the limit of {MAX_VARIABLES} "
                        f"(MAX_VARIABLES); none was read")
        elements = []
    for position, el in enumerate(elements, start=1):
        read = reader.read(el, position)
        if reader.remaining < 0:
            break
        if read is None:
            continue
        element_vars, vr, derivative = read
        variables.extend(element_vars)
        if not element_vars and vr >= 0:
            empty_arrays.add(vr)  # an array of size 0 (a structural parameter of 0): no elements
        elif derivative is not None:
            derivative_refs.append((element_vars, derivative))
    return variables, derivative_refs, empty_arrays


def _structural_sizes(elements: list[ET.Element], version: str) -> dict[int, int]:
    """Value reference -> integer start of each FMI 3 structural parameter (array sizes come from
    them, so they are read before any variable); unreadable ones are left to the variable checks."""
    sizes: dict[int, int] = {}
    if version == "3.0":
        for el in elements:
            if el.get("causality") == "structuralParameter" and el.get("valueReference") is not None:
                try:
                    sizes[int(el.get("valueReference"))] = int(el.get("start", "").split()[0])
                except (ValueError, IndexError):
                    pass
    return sizes


class _VariableReader:
    """Reads one variable element after the other, checking names and value references across them.

    Parameters
    ----------
    type_defs : dict
        The type definitions (:func:`_type_definitions`).
    structural_sizes : dict of int to int
        FMI 3 structural parameters' values by value reference (:func:`_structural_sizes`).
    problems : list of str
        Each problem found is appended here.
    """

    def __init__(self, version: str, type_defs: dict[str, dict], structural_sizes: dict[int, int],
                 problems: list[str]):
        self.version = version
        self.type_defs = type_defs
        self.structural_sizes = structural_sizes
        self.problems = problems
        self.names_seen: dict[str, int] = {}
        #: variables (array elements counted) that may still be made; < 0 once the limit is passed
        self.remaining = MAX_VARIABLES
        self.vr_seen: dict[tuple[str, int], str] = {}

    def read(self, el: ET.Element, position: int) -> tuple[list[VariableInfo], int, str | None] | None:
        """``(elements, value reference, derivative attribute)`` of the variable ``el``, or None
        where its element or type cannot be read at all.

        Parameters
        ----------
        el : Element
            The variable's element (FMI 2 ``<ScalarVariable>``, FMI 3 ``<Float64>`` etc.).
        position : int
            Its 1-based position in ``<ModelVariables>`` (the FMI 2 index).
        """
        problems = self.problems
        typed = _typed_attributes(el, f"variable #{position}", self.version, problems)
        if typed is None:
            return None
        type_name, attrs, type_attrs = typed
        name, label = self._name(attrs, position)
        shape = _array_shape(el, label, self.structural_sizes, problems) if self.version == "3.0" else ()
        vr = _value_reference(attrs.get("valueReference"), label, problems)
        if vr >= 0:
            # FMI 3: unique over all variables; FMI 2: shared only by aliases of the same type
            key = ("*", vr) if self.version == "3.0" else (type_name, vr)
            if key in self.vr_seen and self.version == "3.0":
                problems.append(f"{label}: valueReference {vr} is also used by {self.vr_seen[key]!r}")
            self.vr_seen.setdefault(key, name)
        causality, variability = _causality_and_variability(attrs, type_name, self.version, label, problems)
        initial = attrs.get("initial")
        start_text = type_attrs.get("start")
        _check_initial_and_start(initial, start_text, causality, label, problems)
        size = math.prod(shape) if shape else 1
        if size > self.remaining:
            problems.append(f"{label}: with its {size} elements the description declares more than "
                            f"{MAX_VARIABLES} variables (array elements counted; the limit MAX_VARIABLES); "
                            f"the variables from here on were not read")
            self.remaining = -1
            return None
        self.remaining -= size
        starts = _parse_starts(type_name, start_text, size, bool(shape), label, problems)
        declared = type_attrs.get("declaredType")
        unit, nominal = _unit_and_nominal(type_name, type_attrs, self.type_defs, label, problems)
        clocked = type_name == "Clock" or attrs.get("clocks") is not None
        element_vars = [VariableInfo(
            name=_element_name(name, shape, k) if shape else name,
            causality=causality, variability=variability, unit=unit, start=starts[k], nominal=nominal,
            description=attrs.get("description"), value_reference=vr, type_name=type_name,
            initial=initial, declared_type=declared, array_name=name if shape else None,
            element=k, array_size=size, clocked=clocked) for k in range(size)]
        return element_vars, vr, type_attrs.get("derivative")

    def _name(self, attrs: dict, position: int) -> tuple[str, str]:
        """``(name, label for messages)``; a missing or repeated name is a problem."""
        name = attrs.get("name")
        if not name:
            self.problems.append(f"variable #{position}: attribute name is missing")
            return f"<unnamed #{position}>", f"variable #{position}"
        label = f"variable {name!r}"
        if name in self.names_seen:
            self.problems.append(f"{label}: name used twice (variables #{self.names_seen[name]} and #{position})")
        else:
            self.names_seen[name] = position
        return name, label


def _typed_attributes(el: ET.Element, label: str, version: str, problems: list[str]
                      ) -> tuple[str, dict, dict] | None:
    """``(type name, variable attributes, type attributes)`` of a variable element, or None.

    FMI 2 keeps ``start``, ``unit``, ``declaredType``, ... on the one type child of a
    ``<ScalarVariable>``; FMI 3 keeps everything on the element named after its type.

    Parameters
    ----------
    el : Element
        The variable's element.
    label : str
        How messages name it (``'variable #3'``).
    problems : list of str
        An element of the wrong kind, or one without exactly one type, is appended here.
    """
    if version == "2.0":
        if el.tag != "ScalarVariable":
            problems.append(f"{label}: element <{el.tag}> in <ModelVariables>, expected <ScalarVariable>")
            return None
        typed = [c for c in el if c.tag in FMI2_TYPES]
        if len(typed) != 1:
            problems.append(f"{label} ({el.get('name')!r}): expected exactly one type element "
                            f"({', '.join(FMI2_TYPES)}), found {len(typed)}")
            return None
        return typed[0].tag, dict(el.attrib), dict(typed[0].attrib)
    if el.tag not in FMI3_TYPES:
        problems.append(f"{label}: unknown element <{el.tag}> in <ModelVariables>")
        return None
    attrs = dict(el.attrib)
    return el.tag, attrs, attrs


def _value_reference(text: str | None, label: str, problems: list[str]) -> int:
    """The ``valueReference`` as an unsigned 32-bit integer; -1 (and a problem) where it is not one.

    Parameters
    ----------
    text : str or None
        The attribute's text (None where it is missing).
    problems : list of str
        A missing or bad value reference is appended here.
    """
    if text is None:
        problems.append(f"{label}: attribute valueReference is missing")
        return -1
    try:
        vr = int(text)
        if vr < 0 or vr > 0xFFFFFFFF:
            raise ValueError
    except ValueError:
        problems.append(f"{label}: valueReference {text!r} is not an unsigned 32-bit integer")
        return -1
    return vr


_PARAMETER_CAUSALITIES = ("parameter", "calculatedParameter", "structuralParameter")


def _causality_and_variability(attrs: dict, type_name: str, version: str, label: str, problems: list[str]
                               ) -> tuple[str, str]:
    """``(causality, variability)`` with the standard's defaults, and their combination checked.

    Parameters
    ----------
    attrs : dict
        The variable's attributes.
    type_name : str
        Its FMI type (a real variable defaults to 'continuous', any other to 'discrete').
    version : str
        ``'2.0'`` or ``'3.0'`` (FMI 3 adds the causality 'structuralParameter').
    problems : list of str
        A value outside the standard's, or a combination the standard forbids, is appended here.
    """
    allowed_causalities = CAUSALITIES[version]
    causality = attrs.get("causality", "local")
    if causality not in allowed_causalities:
        problems.append(f"{label}: causality {causality!r} is not one of {', '.join(allowed_causalities)}")
    real = type_name in REAL_TYPES
    default_variability = "continuous" if real else "discrete"
    if causality in _PARAMETER_CAUSALITIES:
        default_variability = "fixed"
    variability = attrs.get("variability", default_variability)
    if variability not in VARIABILITIES:
        problems.append(f"{label}: variability {variability!r} is not one of {', '.join(VARIABILITIES)}")
        return causality, variability
    if causality in _PARAMETER_CAUSALITIES and variability not in ("fixed", "tunable"):
        problems.append(f"{label}: causality {causality!r} needs variability 'fixed' or 'tunable', not {variability!r}")
    if causality == "independent" and variability != "continuous":
        problems.append(f"{label}: causality 'independent' needs variability 'continuous', not {variability!r}")
    if causality in ("input", "independent") and variability in ("constant", "fixed", "tunable"):
        problems.append(f"{label}: causality {causality!r} cannot have variability {variability!r}")
    if variability == "continuous" and not real:
        problems.append(f"{label}: variability 'continuous' is only allowed for real variables, not {type_name}")
    return causality, variability


def _check_initial_and_start(initial: str | None, start_text: str | None, causality: str, label: str,
                             problems: list[str]) -> None:
    """Check ``initial`` and whether a start value is present where the standard wants one.

    Parameters
    ----------
    initial : str or None
        The ``initial`` attribute.
    start_text : str or None
        The ``start`` attribute's text.
    causality : str
        The variable's causality (parameters need a start value, the independent variable has none).
    problems : list of str
        Each problem is appended here.
    """
    if initial is not None and initial not in INITIALS:
        problems.append(f"{label}: initial {initial!r} is not one of {', '.join(INITIALS)}")
    if initial == "calculated" and start_text is not None:
        problems.append(f"{label}: initial='calculated' must not have a start value (has start={start_text!r})")
    if causality in ("parameter", "structuralParameter") and start_text is None:
        problems.append(f"{label}: a {causality} needs a start value")
    if causality == "independent" and start_text is not None:
        problems.append(f"{label}: the independent variable must not have a start value")


def _unit_and_nominal(type_name: str, type_attrs: dict, type_defs: dict[str, dict], label: str,
                      problems: list[str]) -> tuple[str | None, float | None]:
    """``(unit, nominal)`` of a variable: its own, else its declared type's.

    Parameters
    ----------
    type_name : str
        The variable's FMI type (a nominal is read for real variables only).
    type_attrs : dict
        The attributes that carry ``unit``, ``nominal`` and ``declaredType``.
    type_defs : dict
        The type definitions (:func:`_type_definitions`).
    problems : list of str
        An undefined declared type, one of another type family, or a nominal that is not a
        finite number is appended here.
    """
    # a declared type lends its unit and nominal where the variable declares none itself
    declared = type_attrs.get("declaredType")
    type_def = {}
    if declared is not None:
        type_def = type_defs.get(declared)
        if type_def is None:
            problems.append(f"{label}: declaredType {declared!r} is not defined in <TypeDefinitions>")
            type_def = {}
        elif type_def["_type"] != type_name:
            problems.append(f"{label}: declaredType {declared!r} is a {type_def['_type']} type, "
                            f"but the variable is {type_name}")
    unit = type_attrs.get("unit", type_def.get("unit"))
    nominal_text = type_attrs.get("nominal", type_def.get("nominal"))
    if type_name not in REAL_TYPES or nominal_text is None:
        return unit, None
    try:
        nominal = float(nominal_text)
        if not math.isfinite(nominal):
            raise ValueError
    except ValueError:
        problems.append(f"{label}: nominal {nominal_text!r} is not a finite number")
        return unit, None
    return unit, nominal


def _reference_resolver(variables: list[VariableInfo], version: str, empty_arrays: set[int],
                        problems: list[str]) -> Callable[[int, str], list[VariableInfo] | None]:
    """``resolve(ref, what)``: the variables a ``ModelStructure`` reference names, or None.

    FMI 2 refers by the 1-based index of the ScalarVariable, FMI 3 by value reference, which
    names a whole array (its elements in order; an array of no element resolves to none).

    Parameters
    ----------
    variables : list of VariableInfo
        All variables, in declaration order.
    empty_arrays : set of int
        Value references of FMI 3 arrays with no element.
    problems : list of str
        A reference to no variable is appended here (``what`` says where it stands).
    """
    by_index = {i: [v] for i, v in enumerate(variables, start=1)}
    by_vr: dict[int, list[VariableInfo]] = {}
    for v in variables:  # FMI 3 value references are unique (a clash is reported already): first wins
        group = by_vr.setdefault(v.value_reference, [])
        if not group or (v.array_name is not None and v.array_name == group[0].array_name):
            group.append(v)

    def resolve(ref: int, what: str) -> list[VariableInfo] | None:
        if version == "2.0":
            v = by_index.get(ref)
            if v is None:
                problems.append(f"{what} refers to variable index {ref}, but there are "
                                f"{len(variables)} variables (indices 1..{len(variables)})")
        else:
            v = by_vr.get(ref)
            if v is None and ref in empty_arrays:
                return []
            if v is None:
                problems.append(f"{what} refers to valueReference {ref}, which no variable has")
        return v

    return resolve


def _derivative_states(derivative_refs: list[tuple[list[VariableInfo], str]], resolve, problems: list[str]
                       ) -> dict[str, VariableInfo]:
    """Derivative name -> the state it is the derivative of (element by element for arrays).

    Parameters
    ----------
    derivative_refs : list of (list of VariableInfo, str)
        Each derivative's elements and its ``derivative`` attribute (:func:`_model_variables`).
    resolve : callable
        From :func:`_reference_resolver`.
    problems : list of str
        A reference that is not an integer, names no variable, a state of another size or one
        that is not real is appended here.
    """
    derivative_of: dict[str, VariableInfo] = {}
    for der_elements, raw in derivative_refs:
        der_name = der_elements[0].array_name or der_elements[0].name
        try:
            ref = int(raw)
        except ValueError:
            problems.append(f"variable {der_name!r}: derivative {raw!r} is not an integer")
            continue
        state = resolve(ref, f"variable {der_name!r} (derivative=)")
        if state is None:
            continue
        if len(state) != len(der_elements):
            problems.append(f"variable {der_name!r} has {len(der_elements)} elements but is declared the "
                            f"derivative of {state[0].array_name or state[0].name!r}, which has {len(state)}")
            continue
        if not state[0].is_real:
            problems.append(f"variable {der_name!r} is declared the derivative of {state[0].name!r}, which is not real")
        for d, s in zip(der_elements, state):
            derivative_of[d.name] = s
    return derivative_of


def _model_structure(root: ET.Element, version: str, variables: list[VariableInfo], resolve,
                     derivative_of: dict[str, VariableInfo], problems: list[str]
                     ) -> tuple[list[StateInfo], list[OutputInfo]]:
    """The states (from the derivatives listed) and outputs of ``<ModelStructure>``.

    Parameters
    ----------
    version : str
        ``'2.0'`` (``<Outputs>/<Unknown index=..>``) or ``'3.0'`` (``<Output valueReference=..>``).
    variables : list of VariableInfo
        All variables (every output must be listed).
    resolve : callable
        From :func:`_reference_resolver`.
    derivative_of : dict
        From :func:`_derivative_states`.
    problems : list of str
        Each problem of each entry, and each output variable not listed, is appended here.
    """
    ms = root.find("ModelStructure")
    states: list[StateInfo] = []
    outputs: list[OutputInfo] = []
    if ms is None:
        problems.append("<ModelStructure> is missing")
        return states, outputs
    if version == "2.0":
        out_els = [] if ms.find("Outputs") is None else list(ms.find("Outputs"))
        der_els = [] if ms.find("Derivatives") is None else list(ms.find("Derivatives"))
        ref_attr = "index"
    else:
        out_els = ms.findall("Output")
        der_els = ms.findall("ContinuousStateDerivative")
        ref_attr = "valueReference"
    for kind_label, els in (("Output", out_els), ("Derivative", der_els)):
        for n, el in enumerate(els, start=1):
            what = f"ModelStructure {kind_label} #{n}"
            entry = _structure_entry(el, what, ref_attr, resolve, problems)
            if entry is None:
                continue
            group, deps = entry
            for var in group:
                if kind_label == "Output":
                    if var.causality != "output":
                        problems.append(f"{what} is {var.name!r}, whose causality is {var.causality!r}, not 'output'")
                    outputs.append(OutputInfo(variable=var, dependencies=deps))
                else:
                    state = derivative_of.get(var.name)
                    if state is None:
                        problems.append(f"{what} is {var.name!r}, which has no derivative= attribute naming its state")
                        continue
                    states.append(StateInfo(state=state, derivative=var, dependencies=deps))
    listed = {o.variable.name for o in outputs}
    for v in variables:
        if v.causality == "output" and v.name not in listed and v.element == 0:
            problems.append(f"variable {v.array_name or v.name!r} has causality 'output' but is not listed "
                            f"in ModelStructure outputs")
    return states, outputs


def _structure_entry(el: ET.Element, what: str, ref_attr: str, resolve, problems: list[str]
                     ) -> tuple[list[VariableInfo], tuple[VariableInfo, ...] | None] | None:
    """``(variables, dependencies)`` of one ``ModelStructure`` entry, or None where it names none.

    Parameters
    ----------
    el : Element
        The entry (an output or a derivative).
    what : str
        How messages name it (``'ModelStructure Output #2'``).
    ref_attr : str
        The attribute that refers to the variable (``'index'`` in FMI 2, ``'valueReference'`` in FMI 3).
    resolve : callable
        From :func:`_reference_resolver`.
    problems : list of str
        A missing or bad reference, bad dependencies and a dependenciesKind of another length
        are appended here.
    """
    raw = el.get(ref_attr)
    if raw is None:
        problems.append(f"{what}: attribute {ref_attr} is missing")
        return None
    try:
        ref = int(raw)
    except ValueError:
        problems.append(f"{what}: {ref_attr} {raw!r} is not an integer")
        return None
    group = resolve(ref, what)
    deps_raw = _reference_list(el.get("dependencies"), f"{what} dependencies", problems)
    deps = None
    if deps_raw is not None:
        deps = tuple(d for r in deps_raw for d in (resolve(r, f"{what} dependencies") or ()))
    kinds_raw = el.get("dependenciesKind")
    if kinds_raw is not None and deps_raw is not None and len(kinds_raw.split()) != len(deps_raw):
        problems.append(f"{what}: {len(deps_raw)} dependencies but {len(kinds_raw.split())} dependenciesKind entries")
    if group is None:
        return None
    return group, deps


def _event_indicators(root, version: str) -> int:
    """The number of event indicators (unparsable counts read as 0; the FMU's own call decides)."""
    if version == "2.0":
        try:
            return max(int(root.get("numberOfEventIndicators", "0")), 0)
        except ValueError:
            return 0
    ms = root.find("ModelStructure")
    return 0 if ms is None else len(ms.findall("EventIndicator"))
