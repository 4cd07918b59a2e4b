"""URDF to ``Model``, through yourdfpy, without loading any mesh.

    model = jaxdyn.io.urdf.load_urdf("panda.urdf")                       # fixed base
    model = jaxdyn.io.urdf.load_urdf("solo12.urdf", floating_base=True)  # free root joint

How a URDF becomes a Model:

* The tree is walked depth-first from the unique root link; a link's children come in the
  order their joints appear in the file. Each URDF joint becomes one ``ModelBuilder.add_body``
  of its child link: placement = the joint's ``<origin>``, axis = ``<axis>`` (default
  ``(1, 0, 0)``), limits of revolute/prismatic joints from ``<limit>`` (``lower``/``upper``
  default to 0 as in the URDF spec), damping from ``<dynamics damping>``. ``<dynamics
  friction>``, effort and velocity limits, calibration and safety controllers are ignored.
* Inertia: mass from ``<mass>``, centre of mass = ``<inertial><origin xyz>``, rotational
  inertia about it rotated into the link frame (``R I R^T``, ``R`` from ``<origin rpy>``).
  A link without ``<inertial>`` is massless (URDF spec); a moving joint that moves only
  massless links is an error (its mass matrix would be singular).
* Fixed joints fold into the parent body (``ModelBuilder``); every link name stays a frame in
  ``model.frame_names``.
* The root link: with ``floating_base=False`` it is welded to the world (its own inertia then
  never matters); with ``floating_base=True`` it gets a ``"free"`` joint named
  ``"root_joint"`` (Pinocchio's name for ``JointModelFreeFlyer``).
* Joint types: revolute, continuous, prismatic, fixed. ``planar`` and ``floating`` are not
  supported. Mimic joints are an error unless ``couple_mimic=True`` (a
  ``jaxdyn.coupling.Coupled``: followers move with their leaders, reduced coordinates, as
  Pinocchio's ``mimic=True``) or ``ignore_mimic=True`` (independent joints, as Pinocchio's
  URDF parser does by default). A mimic tag on a fixed joint is ignored (nothing moves).

yourdfpy recovers from malformed XML (it logs and returns a partial model) and fills missing
inertia entries with 1.0, so the file is first parsed strictly with lxml and checked here:
every error is a ``jaxdyn.ModelError`` naming the file and the link or joint.

Where Pinocchio's parser (urdfdom) is lenient, so is this one, with a ``UserWarning`` naming
the file and the element: an XML declaration whose version is not 1.x or that does not come
first is ignored; a joint whose lower limit exceeds its upper one (a common way to write
"unlimited") is unlimited; ``<visual>`` and ``<collision>`` are never read, so geometry
yourdfpy does not know (``<plane>``, ``<cdf>``, other simulators' tags, an empty
``<geometry>``) does not matter.
"""

from __future__ import annotations

import io
import math
import os
import re
import warnings

import numpy as np
from lxml import etree

from ..builder import ModelBuilder, ModelError
from ..joint_types import FIXED, FROM_URDF
from ..model import Model

#: URDF joint type -> jaxdyn joint type (the joint-type table's, and fixed joints to fold).
_JOINT_TYPES = {**FROM_URDF, "fixed": FIXED}
_UNSUPPORTED = ("planar", "floating")
_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")

#: Name of the free joint added by ``floating_base=True`` (as in Pinocchio).
ROOT_JOINT_NAME = "root_joint"


def load_urdf(path, floating_base: bool = False, dtype=None, *,
              ignore_mimic: bool = False, couple_mimic: bool = False,
              invalid_inertia: str = "raise") -> Model:
    """Load a URDF file as a ``Model``; meshes are never read (they may be missing).

    Args:
        path: the ``.urdf`` file.
        floating_base: give the root link a free joint ``"root_joint"`` (q: position and
            quaternion wxyz; qd: body twist [angular; linear]) instead of welding it to the
            world.
        dtype: float dtype of the model's arrays (default: float64 if ``jax_enable_x64`` is
            on, else float32).
        ignore_mimic: treat ``<mimic>`` joints as independent joints instead of raising.
        couple_mimic: return a ``jaxdyn.coupling.Coupled``: mimic joints follow their
            leaders (``q_f = multiplier q_l + offset``) and the coupling module's functions
            work in the independent coordinates (as Pinocchio's ``mimic=True``).
        invalid_inertia: ``"raise"`` (default) or ``"warn"``: what a link whose inertia is
            not positive semi-definite gets (``"warn"`` keeps it, as Pinocchio does).
    Returns:
        the Model (a ``Coupled`` with ``couple_mimic=True``).
    Raises:
        FileNotFoundError: ``path`` is not a file.
        jaxdyn.ModelError: the URDF is malformed or describes something jaxdyn cannot
            represent (the message names the file and the link or joint).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"URDF file not found: {path!r}")
    with open(path, "rb") as f:
        data = f.read()
    return _load(data, path, floating_base, dtype, ignore_mimic, invalid_inertia, couple_mimic)


def load_urdf_string(xml, floating_base: bool = False, dtype=None, source: str = "<string>",
                     *, ignore_mimic: bool = False, couple_mimic: bool = False,
                     invalid_inertia: str = "raise") -> Model:
    """``load_urdf`` of URDF text (``str`` or ``bytes``); ``source`` names it in errors."""
    data = xml.encode("utf-8") if isinstance(xml, str) else bytes(xml)
    return _load(data, source, floating_base, dtype, ignore_mimic, invalid_inertia,
                 couple_mimic)


# ------------------------------------------------------------------------------------------


def _load(data: bytes, source: str, floating_base: bool, dtype, ignore_mimic: bool,
          invalid_inertia: str, couple_mimic: bool = False) -> Model:
    root = _parse_strict(_xml_declaration(data, source), source)
    _Checker(source).robot(root)
    _drop_geometry(root, source)

    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(etree.tostring(root)), build_scene_graph=False, load_meshes=False,
            build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as e:  # the strict checks should have caught it; never pass it silently
        raise ModelError(f"yourdfpy could not parse {source}: {type(e).__name__}: {e}") from e
    robot = urdf.robot
    if ignore_mimic and couple_mimic:
        raise ValueError("pass ignore_mimic=True or couple_mimic=True, not both")
    model, mimics = _build(robot, source, floating_base, dtype, ignore_mimic or couple_mimic,
                           invalid_inertia)
    if not couple_mimic:
        return model
    from ..coupling import couple

    try:
        return couple(model, mimics)
    except ModelError as e:
        raise ModelError(f"{e} in {source}") from None


_DECLARATION = re.compile(rb"<\?xml\s[^>]*?\?>")
_KNOWN_GEOMETRY = ("box", "cylinder", "sphere", "mesh", "capsule")


def _xml_declaration(data: bytes, source: str) -> bytes:
    """``data`` without an XML declaration that libxml2 rejects but urdfdom reads: a version
    other than 1.x, or one that does not open the file. Its encoding is kept."""
    m = _DECLARATION.search(data)
    if m is None:
        return data
    decl = m.group(0)
    version = re.search(rb"""version\s*=\s*["']([^"']*)["']""", decl)
    first = m.start() == 0 or (m.start() == 3 and data.startswith(b"\xef\xbb\xbf"))
    if first and version is not None and re.fullmatch(rb"1\.\d+", version.group(1)):
        return data
    text = decl.decode("ascii", "replace")
    why = "does not open the file" if not first else "has a version other than 1.x"
    warnings.warn(f"{source}: the XML declaration {text!r} {why}; ignored (as urdfdom does)",
                  UserWarning, stacklevel=4)
    rest = data[:m.start()] + data[m.end():]
    encoding = re.search(rb"""encoding\s*=\s*["']([^"']*)["']""", decl)
    if encoding is None:
        return rest
    return b'<?xml version="1.0" encoding="' + encoding.group(1) + b'"?>' + rest.lstrip()


def _drop_geometry(root, source: str) -> None:
    """Remove ``<visual>`` and ``<collision>`` (jaxdyn reads no geometry), with a warning for
    geometry that yourdfpy would fail on."""
    for el in list(root.iter("visual", "collision")):
        link = el.getparent()
        geometry = el.find("geometry")
        shapes = [] if geometry is None else [c for c in geometry if isinstance(c.tag, str)]
        unknown = [c.tag for c in shapes if c.tag not in _KNOWN_GEOMETRY]
        if geometry is not None and (unknown or not shapes):
            what = f"<{unknown[0]}>" if unknown else "an empty <geometry>"
            warnings.warn(f"{source}: link {link.get('name')!r} has {what} in its <{el.tag}>,"
                          " which URDF does not define; ignored (jaxdyn reads no geometry)",
                          UserWarning, stacklevel=4)
        link.remove(el)


def _parse_strict(data: bytes, source: str):
    parser = etree.XMLParser(remove_blank_text=True, resolve_entities=False, no_network=True)
    try:
        root = etree.fromstring(data, parser=parser)
    except etree.XMLSyntaxError as e:
        raise ModelError(f"malformed XML in {source}: {e}") from e
    if root is None:
        raise ModelError(f"malformed XML in {source}: empty document")
    if root.tag != "robot":
        raise ModelError(f"the root element of {source} is <{root.tag}>, not <robot>: "
                         "not a URDF")
    for el in root.iter():
        if isinstance(el.tag, str) and el.tag.startswith("{") and "xacro" in el.tag:
            raise ModelError(f"{source} is a xacro file (it holds <xacro:"
                             f"{etree.QName(el).localname}>): expand it with xacro first")
    return root


class _Checker:
    """Strict checks of the XML tree (what yourdfpy would let through or guess)."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, what: str, msg: str):
        raise ModelError(f"{msg} ({what} in {self.source})")

    def floats(self, elem, attr: str, n: int, what: str, required: bool = False):
        text = elem.get(attr)
        if text is None:
            if required:
                self.fail(what, f"<{elem.tag}> misses the attribute {attr!r}")
            return None
        try:
            vals = [float(t) for t in text.split()]
        except ValueError:
            self.fail(what, f"<{elem.tag} {attr}={text!r}> is not a list of numbers")
        if len(vals) != n:
            self.fail(what, f"<{elem.tag} {attr}={text!r}> must hold {n} number(s), "
                            f"got {len(vals)}")
        return vals

    def origin(self, parent, what: str):
        o = parent.find("origin")
        if o is not None:
            for attr in ("xyz", "rpy"):
                vals = self.floats(o, attr, 3, what)
                if vals is not None and not all(math.isfinite(v) for v in vals):
                    self.fail(what, f"<origin {attr}> holds a non-finite value: {vals}")

    def robot(self, root):
        if not root.get("name"):
            raise ModelError(f"<robot> misses its 'name' in {self.source}")
        links = set()
        for el, name in self.named(root, "link"):
            links.add(name)
            self.inertial(el, f"link {name!r}")
        if not links:
            raise ModelError(f"{self.source} has no <link>")
        for el, name in self.named(root, "joint"):
            self.joint(el, f"joint {name!r}", links)

    def named(self, root, tag: str):
        """(element, name) of every ``<tag>``, each with a name of its own."""
        seen = set()
        for el in root.findall(tag):
            name = el.get("name")
            if not name:
                self.fail(f"{tag} number {len(seen) + 1}", f"a <{tag}> misses its 'name'")
            if name in seen:
                self.fail(f"{tag} {name!r}", f"duplicate {tag} name")
            seen.add(name)
            yield el, name

    def inertial(self, link, what: str):
        el = link.find("inertial")
        if el is None:
            return
        self.origin(el, what)
        mass = el.find("mass")
        if mass is None:
            self.fail(what, "<inertial> has no <mass>")
        self.finite(mass, "value", what)
        inertia = el.find("inertia")
        if inertia is None:
            self.fail(what, "<inertial> has no <inertia>")
        for key in _INERTIA_KEYS:
            self.finite(inertia, key, what)

    def finite(self, elem, attr: str, what: str):
        (v,) = self.floats(elem, attr, 1, what, required=True)
        if not math.isfinite(v):
            self.fail(what, f"<{elem.tag} {attr}={elem.get(attr)!r}> is not a finite number")

    def joint(self, el, what: str, links: set[str]):
        jtype = el.get("type")
        if jtype is None:
            self.fail(what, "<joint> misses its 'type'")
        if jtype in _UNSUPPORTED:
            self.fail(what, f"unsupported joint type {jtype!r}; supported: "
                            f"{sorted(_JOINT_TYPES)}")
        if jtype not in _JOINT_TYPES:
            self.fail(what, f"unknown joint type {jtype!r}; URDF joint types are "
                            f"{sorted(list(_JOINT_TYPES) + list(_UNSUPPORTED))}")
        for tag in ("parent", "child"):
            sub = el.find(tag)
            if sub is None or not sub.get("link"):
                self.fail(what, f"<joint> misses <{tag} link=...>")
            if sub.get("link") not in links:
                self.fail(what, f"the joint names an unknown {tag} link {sub.get('link')!r}")
        self.origin(el, what)
        axis = el.find("axis")
        if axis is not None:
            self.floats(axis, "xyz", 3, what)
        limit = el.find("limit")
        if jtype in ("revolute", "prismatic"):
            if limit is None:
                self.fail(what, f"a {jtype} joint needs a <limit> (URDF spec)")
        if limit is not None:
            for attr in ("lower", "upper"):
                v = self.floats(limit, attr, 1, what)
                if v is not None and math.isnan(v[0]):
                    self.fail(what, f"<limit {attr}> is NaN")
        dyn = el.find("dynamics")
        if dyn is not None:
            self.floats(dyn, "damping", 1, what)
        mimic = el.find("mimic")
        if mimic is not None and not mimic.get("joint"):
            self.fail(what, "<mimic> misses its 'joint'")


def _tree(robot, source: str):
    """Root link name and ``children[link] = [joint, ...]`` in file order; checks that the
    links form one tree."""
    link_names = [link.name for link in robot.links]
    children: dict[str, list] = {name: [] for name in link_names}
    parent_joint: dict[str, str] = {}
    for j in robot.joints:
        if j.parent == j.child:
            raise ModelError(f"joint {j.name!r} connects link {j.child!r} to itself "
                             f"(closed loop) in {source}")
        if j.child in parent_joint:
            raise ModelError(
                f"link {j.child!r} has two parent joints ({parent_joint[j.child]!r} and "
                f"{j.name!r}): closed kinematic loops are not supported, a URDF must be a "
                f"tree, in {source}")
        parent_joint[j.child] = j.name
        children[j.parent].append(j)
    roots = [name for name in link_names if name not in parent_joint]
    if not roots:
        raise ModelError(f"no root link in {source}: every link is the child of a joint, so "
                         "the joints form a closed loop")
    if len(roots) > 1:
        raise ModelError(f"several root links {roots} in {source}: a URDF must form a single "
                         "tree (is a joint missing?)")
    seen = set()
    stack = [roots[0]]
    while stack:
        name = stack.pop()
        seen.add(name)
        stack.extend(j.child for j in children[name])
    lost = [name for name in link_names if name not in seen]
    if lost:
        raise ModelError(f"links {lost} are not connected to the root link {roots[0]!r}: "
                         f"their joints form a closed loop, in {source}")
    return roots[0], children


def _inertial(link):
    """(mass, com (3,), inertia about the com in link axes (3, 3)) of a yourdfpy Link."""
    inertial = link.inertial
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    T = np.eye(4) if inertial.origin is None else np.asarray(inertial.origin, float)
    R, com = T[:3, :3], T[:3, 3]
    I = np.asarray(inertial.inertia, float)
    return float(inertial.mass), com, R @ I @ R.T


def _build(robot, source: str, floating_base: bool, dtype, ignore_mimic: bool,
           invalid_inertia: str):
    """(the Model with every joint independent, {mimic joint: (leader, multiplier, offset)})."""
    root, children = _tree(robot, source)
    links = {link.name: link for link in robot.links}
    mimics: dict[str, tuple[str, float, float]] = {}
    b = ModelBuilder(source=source, invalid_inertia=invalid_inertia)

    def add(link_name, parent, joint, joint_name, **kw):
        mass, com, inertia = _inertial(links[link_name])
        b.add_body(link_name, parent=parent, joint=joint, joint_name=joint_name,
                   mass=mass, com=com, inertia=inertia, **kw)

    if floating_base:
        add(root, None, "free", ROOT_JOINT_NAME)
    else:
        add(root, None, "fixed", f"{root}_world_weld")

    # Depth first, children in file order: push them reversed so the first pops first.
    stack = list(reversed(children[root]))
    while stack:
        j = stack.pop()
        jtype = _JOINT_TYPES[j.type]
        if j.mimic is not None and jtype != "fixed" and not ignore_mimic:
            raise ModelError(
                f"joint {j.name!r} mimics {j.mimic.joint!r} in {source}: pass "
                "couple_mimic=True to couple them (jaxdyn.coupling: reduced coordinates, as "
                "Pinocchio's mimic=True) or ignore_mimic=True to treat it as an independent "
                "joint (as Pinocchio's URDF parser does by default)")
        if j.mimic is not None and jtype != "fixed":
            mimics[j.name] = (j.mimic.joint, 1.0 if j.mimic.multiplier is None
                              else float(j.mimic.multiplier),
                              0.0 if j.mimic.offset is None else float(j.mimic.offset))
        T = np.eye(4) if j.origin is None else np.asarray(j.origin, float)
        kw = {"xyz": T[:3, 3], "rotation": T[:3, :3]}
        if jtype != "fixed":
            kw["axis"] = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), float)
            damping = j.dynamics.damping if j.dynamics is not None else None
            kw["damping"] = 0.0 if damping is None else float(damping)
        if jtype in ("revolute", "prismatic"):
            lim = j.limit
            kw["lower"] = 0.0 if lim.lower is None else float(lim.lower)
            kw["upper"] = 0.0 if lim.upper is None else float(lim.upper)
            if kw["lower"] > kw["upper"]:
                warnings.warn(f"{source}: joint {j.name!r} has lower limit {kw['lower']:g} > "
                              f"upper limit {kw['upper']:g}; treated as unlimited",
                              UserWarning, stacklevel=4)
                kw["lower"], kw["upper"] = -math.inf, math.inf
        add(j.child, j.parent, jtype, j.name, **kw)
        stack.extend(reversed(children[j.child]))
    return b.build(dtype), mimics
