"""Statistics across seeds for the benchmarks: IQM with stratified-bootstrap intervals (rliable), learning curves."""

import warnings
from typing import Any

import numpy as np
from scipy import stats


def iqm_with_interval(scores: dict[str, list[float]], reps: int = 2000, seed: int = 0) -> dict[str, dict[str, float]]:
    """
    Interquartile mean of per-run scores with a 95% stratified-bootstrap confidence interval (rliable,
    Agarwal et al., NeurIPS 2021).

    :param scores: per algorithm, one score per run
    :param reps: bootstrap replications
    :param seed: seed of the bootstrap
    :return: per algorithm ``{"iqm", "ci_low", "ci_high", "runs"}``
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # arch's FutureWarnings on import
        from rliable import library, metrics

    score_dict = {algo: np.asarray(values, dtype=np.float64).reshape(-1, 1) for algo, values in scores.items()}
    point, interval = library.get_interval_estimates(
        score_dict,
        lambda x: np.array([metrics.aggregate_iqm(x)]),
        reps=reps,
        random_state=np.random.RandomState(seed),
    )
    return {
        algo: {
            "iqm": float(point[algo][0]),
            "ci_low": float(interval[algo][0][0]),
            "ci_high": float(interval[algo][1][0]),
            "runs": len(scores[algo]),
        }
        for algo in scores
    }


def curve_band(curves: list[list[dict[str, float]]], n_points: int = 50) -> dict[str, np.ndarray]:
    """
    Mean learning curve across seeds with a 95% t-interval, on a common timestep grid (each run's curve
    interpolated linearly; the grid stops where the shortest run stops).

    :param curves: per run, its points ``{"timesteps", "mean_return"}``
    :param n_points: grid size
    :return: ``timesteps``, ``mean``, ``low``, ``high`` arrays
    """
    runs = [c for c in curves if c]
    start = max(c[0]["timesteps"] for c in runs)
    stop = min(c[-1]["timesteps"] for c in runs)
    grid = np.linspace(start, stop, n_points) if stop > start else np.array([stop])
    values = np.array(
        [np.interp(grid, [p["timesteps"] for p in c], [p["mean_return"] for p in c]) for c in runs], dtype=np.float64
    )
    mean = values.mean(axis=0)
    if len(runs) > 1:
        half_width = stats.t.ppf(0.975, len(runs) - 1) * values.std(axis=0, ddof=1) / np.sqrt(len(runs))
    else:
        half_width = np.zeros_like(mean)
    return {"timesteps": grid, "mean": mean, "low": mean - half_width, "high": mean + half_width}


def plot_learning_curves(curves: dict[str, list[list[dict[str, float]]]], title: str, path: Any) -> None:
    """
    :param curves: per algorithm, per run, its learning-curve points
    :param title: plot title
    :param path: PNG file to write
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4.5))
    for algo, runs in curves.items():
        if not any(runs):
            continue
        band = curve_band(runs)
        axes.plot(band["timesteps"], band["mean"], label=f"{algo} ({len(runs)} seeds)")
        axes.fill_between(band["timesteps"], band["low"], band["high"], alpha=0.2)
    axes.set_xlabel("env steps")
    axes.set_ylabel("mean return of the policy (deterministic)")
    axes.set_title(title)
    axes.grid(alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
