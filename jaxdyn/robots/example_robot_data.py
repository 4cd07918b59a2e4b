"""Where the URDFs of the ``example-robot-data`` package are.

``pip install example-robot-data`` (6.x) installs Pinocchio's collection of robot files but
no importable Python module: the files sit under ``cmeel.prefix/share/example-robot-data/
robots/`` in the environment's site-packages. ``example_robot_data_path`` finds them::

    import jaxdyn
    path = jaxdyn.robots.example_robot_data_path("talos_data/robots/talos_reduced.urdf")
    talos = jaxdyn.load_urdf(path, floating_base=True)

The environment variable ``JAXDYN_ROBOTS_DIR`` points it at another copy of that
``robots/`` folder (e.g. a few files carried to a machine without the package). Some files
need loader options: mimic joints (``ignore_mimic=True`` or ``couple_mimic=True``) or
inertias that are not positive semi-definite (``invalid_inertia="warn"``); the errors say
which.
"""

from __future__ import annotations

import os

_IN_PACKAGE = ("cmeel.prefix", "share", "example-robot-data", "robots")


def example_robot_data_path(relative: str = "") -> str:
    """Absolute path of ``relative`` (e.g. ``"panda_description/urdf/panda.urdf"``) in
    example-robot-data's ``robots/`` folder; ``""``: the folder itself.

    Raises:
        FileNotFoundError: the package is not installed (and ``JAXDYN_ROBOTS_DIR`` is not
            set), or it has no such file; the message says how to install it or lists the
            robot folders.
    """
    root = os.environ.get("JAXDYN_ROBOTS_DIR") or _package_root()
    path = os.path.join(root, relative)
    if relative and not os.path.exists(path):
        folders = sorted(d for d in os.listdir(root) if os.path.isdir(os.path.join(root, d)))
        raise FileNotFoundError(f"example-robot-data has no {relative!r} (in {root}); its "
                                f"robot folders: {', '.join(folders)}")
    return path


def _package_root() -> str:
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise FileNotFoundError(
            "example-robot-data is not installed: pip install example-robot-data (or set "
            "JAXDYN_ROBOTS_DIR to a copy of its robots/ folder)") from None
    root = os.fspath(dist.locate_file(os.path.join(*_IN_PACKAGE)))
    if not os.path.isdir(root):
        raise FileNotFoundError(f"example-robot-data {dist.version} is installed but has no "
                                f"{'/'.join(_IN_PACKAGE)} folder (looked in {root})")
    return root
