"""`make run`: the project's main job on the simulation backend."""

from __future__ import annotations


def main() -> None:
    """Run the main job (grows with the runner; for now a short model demo)."""
    import numpy as np

    from msmctl.hysteresis import Preisach

    model = Preisach.grid(n=35, density="random", seed=0)
    t = np.arange(0, 2.0, 1 / 2000)
    u = 2.5 + 2.5 * np.sin(2 * np.pi * t)
    y = model.apply(u)
    print(f"Preisach 35x35 ({model.alpha.size} relays): output range {y.min():.3f} .. {y.max():.3f}")


if __name__ == "__main__":
    main()
