import numpy as np

def multisine(t: np.ndarray, offset: float, amplitudes: np.ndarray, omegas: np.ndarray,
              phases: np.ndarray, out: np.ndarray) -> None: ...
