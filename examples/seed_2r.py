"""The planar 2R arm of Lynch & Park, Modern Robotics: Mechanics, Planning, and Control
(Cambridge University Press, 2017), section 8.1 (L1 = L2 = m1 = m2 = 1, point masses at the
link ends), with jaxdyn: figures 8.2, 8.3 and 8.4 and the numbers the book discusses.

    python examples/seed_2r.py           # PNGs in examples/figures/ (a few seconds)
    python examples/seed_2r.py --quick   # what make test runs; PNGs in out/examples/ (ignored
                                         # by git)
    python examples/seed_2r.py --quick --out /tmp/seed_2r   # --out chooses the folder

Figure 8.2: accelerations of m2 at theta = (0, 90 deg), qdd = 0: the centripetal ones of
each joint alone and the Coriolis one when both turn, from ``frame_acceleration``.
Figure 8.3: the torque (mass) ellipsoid ``M`` maps the unit ball of joint accelerations onto,
and the acceleration ellipsoid of ``M^-1``, at (0, 90 deg) and (0, 150 deg).
Figure 8.4: the end-effector force ellipsoid of ``Lambda`` and the acceleration ellipsoid of
``Lambda^-1`` at the same configurations, and the force (1, 0) at (0, 150 deg) with the
acceleration it causes.
"""

from __future__ import annotations

import argparse
import os

import jax
import numpy as np

import jaxdyn

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = os.path.join(HERE, "figures")  # the committed figures (full runs)
QUICK_OUT = os.path.join(os.path.dirname(HERE), "out", "examples")  # quick runs (git-ignored)
XY = (3, 4)  # the end-effector's (x, y) rows of [angular; linear]
CONFIGS = {"(0, 90 deg)": np.array([0.0, np.pi / 2]),
           "(0, 150 deg)": np.array([0.0, 5 * np.pi / 6])}


def accelerations_of_m2(model, theta, rates):
    """Figure 8.2: (a_cent1, a_cent2, a_cor) of m2 for joint rates (w1, w2), qdd = 0."""
    w1, w2 = rates
    acc = lambda qd: np.asarray(jaxdyn.jacobian_dot_times_qd(
        model, theta, np.asarray(qd, float), "end_effector"))[3:5]
    a_cent1, a_cent2, a_both = acc([w1, 0.0]), acc([0.0, w2]), acc([w1, w2])
    return a_cent1, a_cent2, a_both - a_cent1 - a_cent2


def joint_space(model, theta):
    M = np.asarray(jaxdyn.mass_matrix(model, theta))
    axes, lengths = (np.asarray(x) for x in jaxdyn.mass_ellipsoid(M))
    return M, axes, lengths


def task_space(model, theta):
    Lam = np.asarray(jaxdyn.end_effector_mass_matrix(model, theta, "end_effector", rows=XY))
    axes, lengths = (np.asarray(x) for x in jaxdyn.mass_ellipsoid(Lam))
    return Lam, axes, lengths


def arm_points(theta, L1=1.0, L2=1.0):
    t1, t2 = theta
    elbow = np.array([L1 * np.cos(t1), L1 * np.sin(t1)])
    return np.array([[0.0, 0.0], elbow, elbow + L2 * np.array([np.cos(t1 + t2),
                                                               np.sin(t1 + t2)])])


def ellipse(A, n=200):
    """Image of the unit circle under the 2x2 matrix A: (2, n)."""
    t = np.linspace(0, 2 * np.pi, n)
    return A @ np.stack([np.cos(t), np.sin(t)])


def compute(model):
    """Every number the book discusses, as a dict (the test checks them)."""
    out = {"fig8_2": dict(zip(("a_cent1", "a_cent2", "a_cor"),
                              accelerations_of_m2(model, CONFIGS["(0, 90 deg)"], (1.0, 1.0))))}
    for name, theta in CONFIGS.items():
        M, axes, lengths = joint_space(model, theta)
        Lam, t_axes, t_lengths = task_space(model, theta)
        out[name] = {"M": M, "mass_axes": axes, "mass_semi_axes": lengths,
                     "acceleration_semi_axes": 1.0 / lengths, "Lambda": Lam,
                     "force_axes": t_axes, "force_semi_axes": t_lengths,
                     "accel_of_unit_fx": np.linalg.solve(Lam, [1.0, 0.0])}
    return out


def report(out):
    f = out["fig8_2"]
    print("Figure 8.2, theta = (0, 90 deg), qd = (1, 1), qdd = 0, accelerations of m2:")
    print(f"  a_cent1 = {f['a_cent1'].round(6)}  (text: (-L1 qd1^2, -L2 qd1^2) = (-1, -1))")
    print(f"  a_cent2 = {f['a_cent2'].round(6)}  (text: (0, -L2 qd2^2) = (0, -1))")
    print(f"  a_cor   = {f['a_cor'].round(6)}  (text: (0, -2 L2 qd1 qd2) = (0, -2))")
    for name in CONFIGS:
        r = out[name]
        print(f"theta = {name}:")
        print(f"  M = {r['M'].round(4).tolist()}")
        print(f"  torque (mass) ellipsoid: semi-axes {r['mass_semi_axes'].round(4)} along "
              f"{r['mass_axes'].T.round(3).tolist()}; acceleration ellipsoid semi-axes "
              f"{r['acceleration_semi_axes'].round(4)}")
        print(f"  Lambda = {r['Lambda'].round(4).tolist()}; force ellipsoid semi-axes "
              f"{r['force_semi_axes'].round(4)} along {r['force_axes'].T.round(3).tolist()}")
        print(f"  force (1, 0) at the end-effector -> acceleration "
              f"{r['accel_of_unit_fx'].round(4)}")
    print("  (text, figure 8.4 at (0, 150 deg): (1, 0) -> (0.4, 0.35); at (0, 90 deg) a force "
          "along y feels m1 + m2 = 2, along x only m2 = 1)")


def plot(out, outdir, dpi):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    paths = []

    def draw_arm(ax, theta):
        pts = arm_points(theta)
        ax.plot(pts[:, 0], pts[:, 1], "-", color="0.3", lw=3)
        ax.plot(pts[1:, 0], pts[1:, 1], "o", color="k", ms=8)
        ax.plot(0, 0, "s", color="k", ms=8)

    def label_beside(ax, point, direction, text, color):
        """``text`` beside ``point`` of an arrow, offset along ``direction`` (perpendicular to
        the arrow) and aligned so that the text extends away from the arrow."""
        n = direction / np.linalg.norm(direction)
        ha = "left" if n[0] > 0.3 else "right" if n[0] < -0.3 else "center"
        va = "bottom" if n[1] > 0.3 else "top" if n[1] < -0.3 else "center"
        ax.annotate(text, point, xytext=7 * n, textcoords="offset points", ha=ha, va=va,
                    color=color, fontsize=10)

    # Figure 8.2
    theta = CONFIGS["(0, 90 deg)"]
    f = out["fig8_2"]
    vec = lambda key: "({:.3g}, {:.3g})".format(*np.round(f[key], 9) + 0.0)  # no -0, 1e-16
    fig, axes = plt.subplots(1, 3, figsize=(11, 4.4))
    panels = [(f"qd = (1, 0): centripetal\na_cent1 = {vec('a_cent1')} m/s^2",
               [("a_cent1", "tab:red")]),
              (f"qd = (0, 1): centripetal\na_cent2 = {vec('a_cent2')} m/s^2",
               [("a_cent2", "tab:blue")]),
              (f"qd = (1, 1): a_cent1 + a_cent2 + Coriolis\na_cor = {vec('a_cor')} m/s^2",
               [("a_cent1", "tab:red"), ("a_cent2", "tab:blue"), ("a_cor", "tab:green")])]
    for ax, (title, arrows) in zip(axes, panels):
        draw_arm(ax, theta)
        start = arm_points(theta)[2]
        for key, color in arrows:
            a = 0.4 * f[key]  # drawn at 0.4 m per m/s^2
            ax.annotate("", start + a, start, arrowprops=dict(
                arrowstyle="-|>", color=color, lw=2, mutation_scale=14, shrinkA=0, shrinkB=0))
            # the label on the right-hand side of the arrow's direction (away from the arm)
            label_beside(ax, start + 0.5 * a, np.array([a[1], -a[0]]), key, color)
            start = start + a
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlim(-0.6, 1.6)
        ax.set_ylim(-0.8, 1.4)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(alpha=0.3)
    fig.suptitle("Figure 8.2: accelerations of m2 at theta = (0, 90 deg), qdd = 0 "
                 "(arrows drawn at 0.4 m per m/s^2)", fontsize=11)
    fig.tight_layout()
    paths.append(os.path.join(outdir, "seed_2r_fig8_2.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    # Figures 8.3 (joint space) and 8.4 (task space)
    for fig_name, key, space in (("8.3", "M", "joint"), ("8.4", "Lambda", "task")):
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
        for ax, (name, theta) in zip(axes, CONFIGS.items()):
            A = out[name][key]
            if space == "task":
                draw_arm(ax, theta)
                centre = arm_points(theta)[2]
                scale = 0.25
            else:
                centre, scale = np.zeros(2), 1.0
            bold = centre[:, None] + scale * ellipse(A)
            dotted = centre[:, None] + scale * ellipse(np.linalg.inv(A))
            ax.plot(*bold, "-", color="tab:blue", lw=2,
                    label="mass ellipsoid (unit accelerations through " + key + ")")
            ax.plot(*dotted, ":", color="tab:orange", lw=2,
                    label="acceleration ellipsoid (unit forces through " + key + "^-1)")
            lengths, axes_ = out[name]["mass_semi_axes" if space == "joint" else
                                       "force_semi_axes"], out[name]["mass_axes" if space ==
                                                                   "joint" else "force_axes"]
            for length, v in zip(lengths, axes_.T):
                ax.plot(*(centre[:, None] + scale * length * np.stack([-v, v], 1)), "-",
                        color="tab:blue", lw=0.8)
            if space == "task" and name == "(0, 150 deg)":
                fx = centre + scale * np.array([1.0, 0.0])
                ax.plot(*fx, "x", color="k", ms=9, mew=2)
                acc = centre + scale * out[name]["accel_of_unit_fx"]
                ax.plot(*acc, "x", color="tab:orange", ms=9, mew=2)
                # the labels in the free space above the ellipses, with leader lines
                a = out[name]["accel_of_unit_fx"]
                ax.annotate(f"acceleration ({a[0]:.2f}, {a[1]:.2f}) m/s^2", acc,
                            xytext=(0.05, 1.3), color="tab:orange", fontsize=9,
                            arrowprops=dict(arrowstyle="-", color="tab:orange", lw=0.8,
                                            shrinkA=2, shrinkB=6))
                ax.annotate("force f = (1, 0) N", fx, xytext=(0.65, 0.9), fontsize=9,
                            arrowprops=dict(arrowstyle="-", color="k", lw=0.8, shrinkA=2,
                                            shrinkB=6))
            ax.set_aspect("equal")
            ax.set_title(f"theta = {name}", fontsize=10)
            if space == "joint":
                ax.set_xlabel("tau1 (N m) or qdd1 (rad/s^2)")
                ax.set_ylabel("tau2 (N m) or qdd2 (rad/s^2)")
            else:
                ax.set_xlabel("x (m); ellipses drawn at 0.25 m per N or m/s^2")
                ax.set_ylabel("y (m)")
                ax.set_xlim(-1.1, 1.6)
                ax.set_ylim(-0.3, 1.6)
            ax.grid(alpha=0.3)
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=9, loc="lower center", ncol=2)
        what = ("joint torque ellipsoids (M) and joint acceleration ellipsoids (M^-1)"
                if space == "joint" else
                "end-effector force ellipsoids (Lambda) and acceleration ellipsoids (Lambda^-1)")
        fig.suptitle(f"Figure {fig_name}: {what}", fontsize=11)
        fig.tight_layout(rect=(0, 0.09, 1, 1))
        paths.append(os.path.join(outdir, f"seed_2r_fig{fig_name.replace('.', '_')}.png"))
        fig.savefig(paths[-1], dpi=dpi)
        plt.close(fig)
    return paths


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="PNGs at 100 dpi in out/examples/ (make test)")
    p.add_argument("--out", default=None,
                   help="folder of the PNGs (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    return args


def main(argv=None):
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    model = jaxdyn.robots.planar_2r(m1=1.0, m2=1.0, L1=1.0, L2=1.0, dtype=np.float64)
    out = compute(model)
    report(out)
    paths = plot(out, args.out, dpi=100 if args.quick else 120)
    for path in paths:
        print("wrote", path)
    return out, paths


if __name__ == "__main__":
    main()
