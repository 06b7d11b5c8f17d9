"""What the figure scripts (make figure-1 ... figure-4, figure-zimm) share: the QUICK switch, the
output folder, statistics with standard errors, the CSV of points and the comparison line.

Statistics (Flyvbjerg & Petersen, J. Chem. Phys. 91, 461 (1989)): a time series is cut into
blocks longer than its correlation time; the standard error of the mean is std(block means)/sqrt(B).
"""

import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def quick() -> bool:
    """QUICK=1 (make figure-N QUICK=1): small systems, about a minute, a smoke run whose numbers
    are printed, not asserted."""
    return os.environ.get("QUICK", "") not in ("", "0")


def outdir(name: str) -> Path:
    """out/figures/<name>/ (the PNG, the CSV and summary.json go there)."""
    d = Path(os.environ.get("FIGURES_OUT", ROOT / "out" / "figures")) / name
    d.mkdir(parents=True, exist_ok=True)
    return d


def block_mean(x, blocks: int = 10):
    """Mean of x (along axis 0) and its standard error from `blocks` block means."""
    x = np.asarray(x, dtype=float)
    m = len(x) // blocks
    if m == 0:
        raise ValueError(f"block_mean: {len(x)} samples cannot make {blocks} blocks")
    b = x[: m * blocks].reshape((blocks, m) + x.shape[1:]).mean(axis=1)
    return b.mean(axis=0), b.std(axis=0, ddof=1) / np.sqrt(blocks)


def autocorrelation(v, lags: int):
    """<v(t0) . v(t0 + t)> for t = 0 .. lags-1 samples, averaged over every time origin, for a
    series of shape (T,) or (T, d) (the dot product over d), by FFT (zero padded, so not
    circular): the unbiased estimate sum_t0 / (T - t)."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    n = len(v)
    if lags > n:
        raise ValueError(f"autocorrelation: {lags} lags from {n} samples")
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(v, size, axis=0)
    acf = np.fft.irfft((f * np.conj(f)).sum(axis=1), size)[:lags]
    return acf / (n - np.arange(lags))


def cross_correlation(a, b, lags: int):
    """<a(t0) . b(t0 + t)> for t = 0 .. lags-1 samples (shapes (T, d)), unbiased, by FFT."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.ndim == 1:
        a, b = a[:, None], b[:, None]
    n = len(a)
    size = 1 << (2 * n - 1).bit_length()
    fa, fb = np.fft.rfft(a, size, axis=0), np.fft.rfft(b, size, axis=0)
    c = np.fft.irfft((np.conj(fa) * fb).sum(axis=1), size)[:lags]
    return c / (n - np.arange(lags))


def write_csv(path: Path, columns: dict, comment: str = "") -> None:
    """Columns of equal length as CSV with a header line (and `# comment` lines first)."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    header = "\n".join(f"# {c}" for c in comment.splitlines() if c) if comment else ""
    with open(path, "w") as f:
        if header:
            f.write(header + "\n")
        f.write(",".join(names) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.8g")


class Report:
    """The comparison a figure prints and keeps in summary.json: measured value, error,
    prediction, and the run time."""

    def __init__(self, name: str):
        self.name, self.rows, self.t0 = name, [], time.time()

    def add(self, what: str, value, error=None, predicted=None, note: str = "") -> None:
        self.rows.append(
            {
                "what": what,
                "value": value,
                "error": error,
                "predicted": predicted,
                "note": note,
            }
        )
        e = "" if error is None else f" ± {error:.3g}"
        p = "" if predicted is None else f"   predicted {predicted:.4g}"
        n = f"   ({note})" if note else ""
        print(f"{self.name}: {what} = {value:.4g}{e}{p}{n}", flush=True)

    def save(self, d: Path) -> None:
        secs = time.time() - self.t0
        mode = "QUICK smoke run: numbers not asserted" if quick() else "full run"
        print(f"{self.name}: {mode}, {secs:.0f} s; files in {d}", flush=True)
        (d / "summary.json").write_text(
            json.dumps(
                {
                    "figure": self.name,
                    "quick": quick(),
                    "seconds": secs,
                    "rows": self.rows,
                },
                indent=1,
            )
        )


def msd(x, lags: int):
    """Mean-square displacement <|x(t0 + t) - x(t0)|^2> for t = 0 .. lags-1 samples, averaged
    over every time origin, for an unwrapped series of shape (T,) or (T, d), by FFT
    (x(t0+t)^2 + x(t0)^2 sums from running sums, minus twice the autocorrelation)."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    x = x - x.mean(axis=0)
    n = len(x)
    if lags > n:
        raise ValueError(f"msd: {lags} lags from {n} samples")
    sq = (x * x).sum(axis=1)
    c = np.concatenate([[0.0], np.cumsum(sq)])
    t = np.arange(lags)
    # sum over t0 of x(t0+t)^2 and of x(t0)^2, t0 = 0 .. n-1-t
    s1 = (c[n] - c[t]) + c[n - t]
    return s1 / (n - t) - 2 * autocorrelation(x, lags)
