"""The subsequence of training steps that a DDPM or DDIM sampler visits."""

import numpy as np

SPACINGS = ("leading", "trailing")


def inference_timesteps(
    num_train_steps: int, num_inference_steps: int, spacing: str = "leading"
) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced steps from noisy to clean, as static NumPy arrays.

    With K = num_train_steps and n = num_inference_steps:
      - "leading" (diffusers' default, as Diffusion Policy uses): t_i = (n - 1 - i) * (K // n),
        e.g. K = 100, n = 10 gives 90, 80, ..., 0. The first step is not the noisiest one.
      - "trailing": t_i = round(K - i * K / n) - 1, e.g. K = 100, n = 10 gives 99, 89, ..., 9.
    For n = K both give K - 1, ..., 0.

    Returns:
      (t, t_prev), int32 arrays of shape (n,): the step of each update and the step it moves to,
      which is the next entry of t, and -1 (the clean data, abar = 1) after the last one.
    """
    if not isinstance(num_train_steps, int) or num_train_steps < 1:
        raise ValueError(f"num_train_steps must be a positive int, got {num_train_steps!r}")
    if not isinstance(num_inference_steps, int) or not 1 <= num_inference_steps <= num_train_steps:
        raise ValueError(
            f"num_inference_steps must be an int in [1, num_train_steps={num_train_steps}], "
            f"got {num_inference_steps!r}"
        )
    if spacing == "leading":
        t = np.arange(num_inference_steps)[::-1] * (num_train_steps // num_inference_steps)
    elif spacing == "trailing":
        stride = num_train_steps / num_inference_steps
        t = np.round(num_train_steps - np.arange(num_inference_steps) * stride) - 1
    else:
        raise ValueError(f"spacing must be one of {SPACINGS}, got {spacing!r}")
    t = t.astype(np.int32)
    t_prev = np.append(t[1:], -1).astype(np.int32)
    return t, t_prev
