"""Array backends for the heavy batched steps: numpy on the CPU, torch (on the GPU when available).

Only the steps that scale with pixels × frames go through a backend: the rFFT over time and the
running K-bin DFT of the mode extraction, and the batched matrix products of the force solve.
The small K-sized algebra (phase rotation, QR, SVD of the ROI basis, the modal recursion) runs in
numpy float64 on the host. Results come back as numpy arrays, so callers never see torch tensors.

>>> be = get_backend("numpy")
>>> be.name, be.to_numpy(be.matmul(be.asarray([[1.0, 2.0]]), be.asarray([[3.0], [4.0]])))
('numpy', array([[11.]]))
"""

from __future__ import annotations

from typing import Any, Literal, Protocol

import numpy as np
from scipy.linalg.blas import sger

from surgemod.errors import ConfigError, MissingDependencyError

__all__ = ["Backend", "NumpyBackend", "TorchBackend", "get_backend", "BackendName"]

BackendName = Literal["numpy", "torch", "auto"]


class Backend(Protocol):
    """Operations the estimator needs on large arrays; arrays are backend-native between calls."""

    name: str

    def asarray(self, a: Any, dtype: str | None = None) -> Any: ...

    def to_numpy(self, a: Any) -> np.ndarray: ...

    def zeros(self, shape: tuple[int, ...], dtype: str) -> Any: ...

    def rfft(self, a: Any, axis: int = 0) -> Any: ...

    def dft_accumulator(self, n_bins: int, n_dof: int) -> Any: ...

    def dft_update(self, acc: Any, w: np.ndarray, x: np.ndarray) -> None: ...

    def dft_planes(self, acc: Any) -> tuple[np.ndarray, np.ndarray]: ...

    def matmul(self, a: Any, b: Any) -> Any: ...

    def abs2_sum(self, a: Any, axis: int) -> Any: ...


class NumpyBackend:
    """numpy on the CPU (default)."""

    name = "numpy"

    def asarray(self, a: Any, dtype: str | None = None) -> np.ndarray:
        """Convert to an ndarray of the given dtype name ("float32", "complex64", ...)."""
        return np.asarray(a, dtype=dtype)

    def to_numpy(self, a: Any) -> np.ndarray:
        """Return as an ndarray."""
        return np.asarray(a)

    def zeros(self, shape: tuple[int, ...], dtype: str) -> np.ndarray:
        """Zero array."""
        return np.zeros(shape, dtype=dtype)

    def rfft(self, a: np.ndarray, axis: int = 0) -> np.ndarray:
        """Real FFT along `axis` (float32 in, complex64 out)."""
        return np.fft.rfft(a, axis=axis)

    def dft_accumulator(self, n_bins: int, n_dof: int) -> np.ndarray:
        """Running-DFT state: real and imaginary planes, float32 (2, B, D), zero."""
        return np.zeros((2, n_bins, n_dof), np.float32)

    def dft_update(self, acc: np.ndarray, w: np.ndarray, x: np.ndarray) -> None:
        """acc += w ⊗ x in place (w complex (B,), x float (D,)) by two BLAS rank-1 updates, no temporaries."""
        xf = np.ascontiguousarray(x, np.float32)
        for plane, part in ((acc[0], w.real), (acc[1], w.imag)):
            out = sger(1.0, xf, np.ascontiguousarray(part, np.float32), a=plane.T, overwrite_a=1)
            if not np.shares_memory(out, plane):  # pragma: no cover - BLAS made a copy
                plane[...] = out.T

    def dft_planes(self, acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(real, imaginary) float32 (B, D) arrays of the accumulated bins (views, no copy)."""
        return acc[0], acc[1]

    def matmul(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Matrix product."""
        return a @ b

    def abs2_sum(self, a: np.ndarray, axis: int) -> np.ndarray:
        """Σ |a|² along `axis`."""
        return np.sum(a.real**2 + a.imag**2, axis=axis)


class TorchBackend:
    """torch on `device` ("cuda" when available unless told otherwise)."""

    name = "torch"

    def __init__(self, device: str | None = None) -> None:
        try:
            import torch
        except ImportError as exc:
            raise MissingDependencyError(
                "the torch backend", "the 'torch' package", "install torch or use --backend numpy"
            ) from exc
        self.torch = torch
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self._dtypes = {
            "float32": torch.float32,
            "float64": torch.float64,
            "complex64": torch.complex64,
            "complex128": torch.complex128,
        }

    def asarray(self, a: Any, dtype: str | None = None) -> Any:
        """Convert to a tensor on the backend's device."""
        t = self.torch
        if isinstance(a, t.Tensor):
            out = a.to(self.device)
        else:
            out = t.as_tensor(np.asarray(a), device=self.device)
        return out.to(self._dtypes[dtype]) if dtype else out

    def to_numpy(self, a: Any) -> np.ndarray:
        """Copy back to host numpy."""
        return a.detach().cpu().numpy()

    def zeros(self, shape: tuple[int, ...], dtype: str) -> Any:
        """Zero tensor."""
        return self.torch.zeros(shape, dtype=self._dtypes[dtype], device=self.device)

    def rfft(self, a: Any, axis: int = 0) -> Any:
        """Real FFT along `axis`."""
        return self.torch.fft.rfft(a, dim=axis)

    def dft_accumulator(self, n_bins: int, n_dof: int) -> Any:
        """Running-DFT state: real and imaginary planes, float32 (2, B, D), on the device."""
        return self.torch.zeros((2, n_bins, n_dof), dtype=self.torch.float32, device=self.device)

    def dft_update(self, acc: Any, w: np.ndarray, x: np.ndarray) -> None:
        """acc += w ⊗ x in place (rank-1 updates of each plane)."""
        xt = self.asarray(x, "float32")
        acc[0].addr_(self.asarray(np.ascontiguousarray(w.real), "float32"), xt)
        acc[1].addr_(self.asarray(np.ascontiguousarray(w.imag), "float32"), xt)

    def dft_planes(self, acc: Any) -> tuple[np.ndarray, np.ndarray]:
        """(real, imaginary) float32 (B, D) host arrays of the accumulated bins."""
        return self.to_numpy(acc[0]), self.to_numpy(acc[1])

    def matmul(self, a: Any, b: Any) -> Any:
        """Matrix product."""
        return a @ b

    def abs2_sum(self, a: Any, axis: int) -> Any:
        """Σ |a|² along `axis`."""
        return self.torch.sum(a.real**2 + a.imag**2, dim=axis)


def get_backend(name: BackendName | str = "numpy", *, device: str | None = None) -> Backend:
    """numpy, torch, or auto (torch when a CUDA GPU is present, else numpy)."""
    if name == "numpy":
        return NumpyBackend()
    if name == "torch":
        return TorchBackend(device)
    if name == "auto":
        try:
            import torch
        except ImportError:
            return NumpyBackend()
        return TorchBackend(device) if torch.cuda.is_available() else NumpyBackend()
    raise ConfigError("backend", name, "one of numpy, torch, auto")
