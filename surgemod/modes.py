"""Image-space mode shapes from the rest-relative displacement of a natural-motion clip (paper §3.3.1).

estimator.md §3: subtract the temporal mean, optional Hann window, rFFT along t; bin k is
f_k = k·fps/T Hz. Drop DC, keep K bins (the first K, or the K largest peaks of the mask-summed
power spectrum), rotate each complex bin to real (θ_k = ½·arg Σ_p U_k(p)², φ_k = Re(e^{−iθ_k} U_k);
never |U_k|, which loses the sign), and orthonormalise the columns over the mask (thin QR, column
order = frequency order, so column k keeps its frequency).

Two paths give the same basis: `modes_from_displacements` (full FFT of the (T, 2N) array, memory
O(N·T)) and `StreamingModes` (a running DFT of only the needed bins, memory O(N·K)).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.linalg import qr
from scipy.signal import find_peaks

from surgemod.backend import Backend, NumpyBackend
from surgemod.errors import ClipTooShortError, ConfigError, ModesFileError

__all__ = [
    "ModeConfig",
    "ModeBasis",
    "modes_from_displacements",
    "StreamingModes",
    "check_clip_length",
    "select_bins",
    "rotate_to_real",
    "orthonormalise",
]

FORMAT_VERSION = 1


@dataclass(frozen=True, kw_only=True)
class ModeConfig:
    """Mode extraction parameters.

    :param k: number of frequency bins kept (paper: 20).
    :param selection: "bins" (bins 1..K) or "peaks" (the K largest peaks of the power spectrum).
    :param window: "hann" (default, limits leakage from clip ends) or "none".
    :param components: "rotate" (one real column per bin) or "split" (Re and Im after rotation:
        2K columns, for non-uniform phases; numerically dependent columns are dropped).
    :param peak_band_factor: streaming + peaks: peaks are looked for in bins 1..factor·K.
    :param spectrum_dofs: streaming: displacement entries sampled for the reported power spectrum.
    :param chunk_dofs: full path: columns per FFT chunk (bounds the temporary complex array).
    """

    k: int = 20
    selection: Literal["bins", "peaks"] = "bins"
    window: Literal["hann", "none"] = "hann"
    components: Literal["rotate", "split"] = "rotate"
    peak_band_factor: int = 3
    spectrum_dofs: int = 4096
    chunk_dofs: int = 16384

    def __post_init__(self) -> None:
        if not (isinstance(self.k, int) and 1 <= self.k <= 10_000):
            raise ConfigError("modes.k", self.k, "an integer in 1..10000")
        if self.selection not in ("bins", "peaks"):
            raise ConfigError("modes.selection", self.selection, "one of bins, peaks")
        if self.window not in ("hann", "none"):
            raise ConfigError("modes.window", self.window, "one of hann, none")
        if self.components not in ("rotate", "split"):
            raise ConfigError("modes.components", self.components, "one of rotate, split")
        for name in ("peak_band_factor", "spectrum_dofs", "chunk_dofs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"modes.{name}", getattr(self, name), ">= 1")


def check_clip_length(n_frames: int, k: int) -> None:
    """Raise ClipTooShortError unless the clip has at least 2K frames (K non-DC rFFT bins)."""
    if n_frames < 2 * k:
        raise ClipTooShortError(n_frames, 2 * k, f"K = {k} modes need 2K frames for K non-DC rFFT bins")


@dataclass(frozen=True, kw_only=True, eq=False)
class ModeBasis:
    """Orthonormal image-space mode shapes over an organ mask.

    :param phi: ndarray, shape (2N, M) or (3N, M), float32: columns orthonormal; rows u of the N mask
        pixels (row-major), then v (u right, v up), then, for an RGB-D basis, w (into the tissue,
        :mod:`surgemod.depth`), px per unit modal coordinate.
    :param mask: ndarray, shape (H, W), bool: the organ mask.
    :param bins: ndarray, shape (M,), int: rFFT bin of each column.
    :param freqs_hz: ndarray, shape (M,): f_k = bin·fps/T of each column.
    :param spectrum_freqs_hz: ndarray, shape (T//2 + 1,): frequency of every rFFT bin.
    :param power: ndarray, shape (T//2 + 1,): mask-summed power Σ_p |U_k(p)|² (px²; streaming:
        estimated from `spectrum_dofs` entries, scaled to the whole mask).
    :param ref_frame: ndarray, shape (H, W, 3), uint8 RGB: reference frame of the modal clip.
    """

    phi: np.ndarray
    mask: np.ndarray
    bins: np.ndarray
    freqs_hz: np.ndarray
    spectrum_freqs_hz: np.ndarray
    power: np.ndarray
    fps: float
    n_frames: int
    window: str
    selection: str
    components: str
    ref_frame: np.ndarray

    def __post_init__(self) -> None:
        n = int(self.mask.sum())
        if self.phi.ndim != 2 or self.phi.shape[0] not in (2 * n, 3 * n):
            raise ModesFileError(
                f"phi has shape {self.phi.shape}, expected (2·{n}, M) or, with depth, (3·{n}, M) for a mask "
                f"of {n} pixels"
            )
        object.__setattr__(self, "_n", n)
        if len(self.bins) != self.phi.shape[1] or len(self.freqs_hz) != self.phi.shape[1]:
            raise ModesFileError("bins/freqs_hz do not match the number of mode columns")

    @property
    def n_pixels(self) -> int:
        """N, the number of mask pixels."""
        return self._n  # type: ignore[attr-defined]

    @property
    def channels(self) -> int:
        """Displacement components per pixel: 2 (u, v) or, for an RGB-D basis, 3 (u, v, w)."""
        return self.phi.shape[0] // self.n_pixels

    @property
    def has_depth(self) -> bool:
        """True for an RGB-D basis (rows u, v and w): estimating with it needs depth, and gives n."""
        return self.channels == 3

    @property
    def n_modes(self) -> int:
        """M, the number of columns (K, or up to 2K for split components)."""
        return self.phi.shape[1]

    @property
    def omega(self) -> np.ndarray:
        """ω_k = 2π f_k in rad/s (f_k already in Hz: no second 2π)."""
        return 2.0 * np.pi * np.asarray(self.freqs_hz, np.float64)

    @property
    def flat_idx(self) -> np.ndarray:
        """np.flatnonzero(mask): the row-major pixel index of each of the N mask pixels."""
        return np.flatnonzero(self.mask.ravel())

    def save(self, path: str | Path) -> None:
        """Write an .npz with the basis, frequencies and power spectrum (no pickles)."""
        np.savez(
            path,
            format_version=np.int64(FORMAT_VERSION),
            phi=self.phi.astype(np.float32),
            mask=self.mask.astype(bool),
            bins=self.bins.astype(np.int64),
            freqs_hz=self.freqs_hz.astype(np.float64),
            spectrum_freqs_hz=self.spectrum_freqs_hz.astype(np.float64),
            power=self.power.astype(np.float64),
            fps=np.float64(self.fps),
            n_frames=np.int64(self.n_frames),
            window=np.str_(self.window),
            selection=np.str_(self.selection),
            components=np.str_(self.components),
            ref_frame=self.ref_frame.astype(np.uint8),
        )

    @classmethod
    def load(cls, path: str | Path) -> ModeBasis:
        """Read a file written by `save`; ModesFileError when it is not one."""
        path = Path(path)
        if not path.is_file():
            raise ModesFileError(f"{path}: no such modes file")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {name: z[name] for name in z.files}
        except (OSError, ValueError) as exc:
            raise ModesFileError(f"{path}: not a modes .npz file ({exc})") from exc
        need = [
            "phi",
            "mask",
            "bins",
            "freqs_hz",
            "spectrum_freqs_hz",
            "power",
            "fps",
            "n_frames",
            "ref_frame",
        ]
        missing = [n for n in need if n not in data]
        if missing:
            raise ModesFileError(f"{path}: not a modes file (missing {', '.join(missing)})")
        return cls(
            phi=data["phi"],
            mask=data["mask"].astype(bool),
            bins=data["bins"],
            freqs_hz=data["freqs_hz"],
            spectrum_freqs_hz=data["spectrum_freqs_hz"],
            power=data["power"],
            fps=float(data["fps"]),
            n_frames=int(data["n_frames"]),
            window=str(data.get("window", "hann")),
            selection=str(data.get("selection", "bins")),
            components=str(data.get("components", "rotate")),
            ref_frame=data["ref_frame"],
        )


def _window(n: int, kind: str) -> np.ndarray:
    """Periodic-free (symmetric) Hann window or ones, float64 (n,)."""
    return np.hanning(n) if kind == "hann" else np.ones(n)


def select_bins(power: np.ndarray, k: int, selection: str, band: int | None = None) -> np.ndarray:
    """The K bins kept, ascending, DC excluded: 1..K, or the K largest local maxima of `power`.

    Peaks are searched in bins 1..band (all when None); when fewer than K peaks exist the
    strongest remaining bins fill the set.
    """
    n_bins = len(power)
    band = n_bins - 1 if band is None else min(band, n_bins - 1)
    if selection == "bins":
        return np.arange(1, k + 1)
    p = np.asarray(power[1 : band + 1], np.float64)
    peaks = find_peaks(p)[0]
    order = peaks[np.argsort(p[peaks])[::-1]]
    chosen = list(order[:k])
    if len(chosen) < k:
        rest = [i for i in np.argsort(p)[::-1] if i not in set(chosen)]
        chosen += rest[: k - len(chosen)]
    return np.sort(np.asarray(chosen, np.int64) + 1)


def rotate_to_real(
    u_re: np.ndarray, u_im: np.ndarray, components: str = "rotate"
) -> tuple[np.ndarray, np.ndarray]:
    """Complex bins given as real and imaginary planes (K, D) -> real columns (D, K) float32 (or
    (D, 2K) for "split"), and each column's bin row.

    θ_k = ½·arg(Σ_p U_k(p)²) makes e^{−iθ_k}U_k as real as possible (estimator.md §3); the sum is
    accumulated in float64, one bin at a time, so no (K, D) temporary is made.
    """
    k, d = u_re.shape
    split = components == "split"
    cols = np.empty((d, 2 * k if split else k), np.float32, order="F")  # Fortran: the QR works in place
    for i in range(k):
        re, im = u_re[i].astype(np.float64), u_im[i].astype(np.float64)
        theta = 0.5 * np.arctan2(2.0 * float(re @ im), float(re @ re) - float(im @ im))  # ½·arg Σ(re + i·im)²
        c, s = np.cos(theta), np.sin(theta)
        cols[:, i] = c * re + s * im  # Re(e^{−iθ} U)
        if split:
            cols[:, k + i] = c * im - s * re  # Im(e^{−iθ} U)
    rows = np.concatenate([np.arange(k), np.arange(k)]) if split else np.arange(k)
    return cols, rows


def orthonormalise(phi: np.ndarray, rows: np.ndarray, *, tol: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Thin QR of (D, M) float32 columns with signs fixed (diag R > 0); drops numerically dependent columns.

    Works in place on a Fortran-ordered float32 `phi` (LAPACK sgeqrf/sorgqr): no (D, M) copies.
    """
    a = np.asarray(phi, np.float32, order="F")
    q, r = qr(a, mode="economic", overwrite_a=True, check_finite=False)
    diag = np.diag(r).astype(np.float64)
    d = np.abs(diag)
    keep = d > tol * max(float(d.max()), 1e-300)
    q *= np.where(diag < 0, -1.0, 1.0).astype(np.float32)[None, :]
    return (q if keep.all() else q[:, keep]), rows[keep]


def _finish(
    cols: np.ndarray,
    rows: np.ndarray,
    bins: np.ndarray,
    power: np.ndarray,
    *,
    fps: float,
    n_frames: int,
    mask: np.ndarray,
    ref_frame: np.ndarray,
    config: ModeConfig,
) -> ModeBasis:
    phi, rows = orthonormalise(cols, rows)
    freqs = np.fft.rfftfreq(n_frames, d=1.0 / fps)
    return ModeBasis(
        phi=np.asarray(phi, np.float32),
        mask=mask.astype(bool),
        bins=bins[rows],
        freqs_hz=freqs[bins[rows]],
        spectrum_freqs_hz=freqs,
        power=np.asarray(power, np.float64),
        fps=float(fps),
        n_frames=int(n_frames),
        window=config.window,
        selection=config.selection,
        components=config.components,
        ref_frame=np.asarray(ref_frame, np.uint8),
    )


def modes_from_displacements(
    x: np.ndarray,
    *,
    fps: float,
    mask: np.ndarray,
    ref_frame: np.ndarray,
    config: ModeConfig | None = None,
    backend: Backend | None = None,
) -> ModeBasis:
    """Full-FFT mode extraction.

    :param x: ndarray, shape (T, 2N), float32, px: rest-relative displacement per frame (u then v).
    :param fps: frame rate in Hz; bin k is k·fps/T Hz.
    :param mask: ndarray, shape (H, W), bool, N pixels.
    :param ref_frame: ndarray, shape (H, W, 3), uint8: stored with the basis.
    """
    config = config or ModeConfig()
    be = backend or NumpyBackend()
    t, d = x.shape
    check_clip_length(t, config.k)
    w = _window(t, config.window).astype(np.float32)[:, None]
    mean = x.mean(axis=0, dtype=np.float64).astype(np.float32)
    power = np.zeros(t // 2 + 1)
    chunks = range(0, d, config.chunk_dofs)

    def chunk_fft(j: int):
        xc = be.asarray((x[:, j : j + config.chunk_dofs] - mean[j : j + config.chunk_dofs]) * w, "float32")
        return be.rfft(xc, axis=0)

    for j in chunks:  # pass 1: the mask-summed power spectrum
        power += be.to_numpy(be.abs2_sum(chunk_fft(j), axis=1)).astype(np.float64)
    bins = select_bins(power, config.k, config.selection)
    u_re = np.empty((len(bins), d), np.float32)
    u_im = np.empty((len(bins), d), np.float32)
    for j in chunks:  # pass 2: keep only the chosen bins
        sel = be.to_numpy(chunk_fft(j)[bins.tolist()])
        u_re[:, j : j + config.chunk_dofs], u_im[:, j : j + config.chunk_dofs] = sel.real, sel.imag
    cols, rows = rotate_to_real(u_re, u_im, config.components)
    del u_re, u_im
    return _finish(
        cols, rows, bins, power, fps=fps, n_frames=t, mask=mask, ref_frame=ref_frame, config=config
    )


class StreamingModes:
    """Running DFT of only the needed bins: feed frames with `update`, then call `finish`.

    Memory is O(N·B) for B accumulated bins (B = K for "bins", peak_band_factor·K for "peaks"),
    independent of T. The window and the temporal mean are applied exactly: the mean's
    contribution mean·W_k is subtracted at the end, so the result equals the full-FFT path.

    :param n_frames: T, known in advance (it sets the bin frequencies and the window).
    :param n_dof: 2N.
    """

    def __init__(
        self,
        *,
        n_frames: int,
        n_dof: int,
        fps: float,
        config: ModeConfig | None = None,
        backend: Backend | None = None,
    ) -> None:
        self.config = config or ModeConfig()
        check_clip_length(n_frames, self.config.k)
        self.be = backend or NumpyBackend()
        self.n_frames, self.n_dof, self.fps = n_frames, n_dof, fps
        n_bins = n_frames // 2 + 1
        band = (
            self.config.k if self.config.selection == "bins" else self.config.peak_band_factor * self.config.k
        )
        self.band = np.arange(1, min(band, n_bins - 1) + 1)
        self.w = _window(n_frames, self.config.window)
        self.acc = self.be.dft_accumulator(len(self.band), n_dof)
        self.sum_x = np.zeros(n_dof, np.float64)
        n_sub = min(n_dof, self.config.spectrum_dofs)
        self.sub = np.linspace(0, n_dof - 1, n_sub).round().astype(np.int64)
        self.sub_series = np.zeros((n_frames, n_sub), np.float32)
        self.t = 0
        self._finished = False

    def update(self, x: np.ndarray) -> None:
        """Add frame t's displacement x, shape (2N,), float32 px."""
        if self.t >= self.n_frames:
            raise ConfigError(
                "StreamingModes.update", self.t + 1, f"at most n_frames = {self.n_frames} frames"
            )
        phase = -2.0 * np.pi * self.band * self.t / self.n_frames
        self.be.dft_update(self.acc, self.w[self.t] * np.exp(1j * phase), x)
        self.sum_x += x
        self.sub_series[self.t] = x[self.sub]
        self.t += 1

    def finish(self, *, mask: np.ndarray, ref_frame: np.ndarray) -> ModeBasis:
        """Select bins, rotate, orthonormalise: the same basis as the full-FFT path."""
        if self.t != self.n_frames:
            raise ClipTooShortError(self.t, self.n_frames, "the stream ended before n_frames frames")
        tt = np.arange(self.n_frames)
        wk = np.exp(-2j * np.pi * np.outer(self.band, tt) / self.n_frames) @ self.w  # DFT of the window
        if self._finished:
            raise ConfigError("StreamingModes.finish", "a second call", "called once per stream")
        self._finished = True
        mean = self.sum_x / self.n_frames  # its DFT is mean·W_k: subtracted below
        re, im = self.be.dft_planes(self.acc)
        band_power = np.empty(len(self.band))
        for i in range(len(self.band)):  # in place, one bin at a time: no (B, D) temporaries
            re[i] -= (wk[i].real * mean).astype(np.float32)
            im[i] -= (wk[i].imag * mean).astype(np.float32)
            band_power[i] = float(re[i].astype(np.float64) @ re[i] + im[i].astype(np.float64) @ im[i])
        # reported spectrum: full-FFT power of the sampled entries, scaled to all 2N entries
        sub = (self.sub_series - self.sub_series.mean(axis=0)) * self.w[:, None]
        power = np.sum(np.abs(np.fft.rfft(sub, axis=0)) ** 2, axis=1) * (self.n_dof / len(self.sub))
        power[self.band] = band_power  # exact where we have the bins
        bins = select_bins(power, self.config.k, self.config.selection, band=int(self.band[-1]))
        if not (len(bins) == len(self.band) and np.all(bins == self.band)):
            re, im = re[bins - 1], im[bins - 1]  # the band starts at bin 1
        cols, rows = rotate_to_real(re, im, self.config.components)
        del re, im
        self.acc = None  # free the accumulator before the QR
        return _finish(
            cols,
            rows,
            bins,
            power,
            fps=self.fps,
            n_frames=self.n_frames,
            mask=mask,
            ref_frame=ref_frame,
            config=self.config,
        )
