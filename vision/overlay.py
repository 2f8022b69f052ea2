"""Debug overlay of a :class:`vision.types.SelectionResult` on its frame."""

from __future__ import annotations

import cv2
import numpy as np

from vision.sectioning import check_frame
from vision.types import SelectionResult

__all__ = ["draw_overlay"]


def draw_overlay(frame_bgr: np.ndarray, result: SelectionResult) -> np.ndarray:
    """BGR copy of the frame with the feasible area tinted, rejected candidates in red, sites
    ranked (best thick green, relaxed orange) and the unusable reason when there is one."""
    frame = check_frame(frame_bgr)
    img = frame.copy() if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    h, w = img.shape[:2]
    if not result.usable:
        cv2.putText(img, result.reason, (5, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 255), 1)
        return img
    if result.feasible is not None:
        anyf = np.asarray(result.feasible.any(axis=0), np.uint8)
        up = cv2.resize(anyf, (w, h), interpolation=cv2.INTER_NEAREST) > 0
        tint = img.copy()
        tint[up] = (0.6 * tint[up] + 0.4 * np.array([0, 255, 0])).astype(np.uint8)
        img = tint
    for s in result.rejected:
        cv2.polylines(img, [np.round(np.array(s.polygon_px)).astype(np.int32)], True,
                      (0, 0, 255), 1)
    for rank, s in enumerate(result.sites):
        col = (0, 165, 255) if s.relaxed else ((0, 255, 0) if rank == 0 else (0, 255, 255))
        cv2.polylines(img, [np.round(np.array(s.polygon_px)).astype(np.int32)], True, col,
                      3 if rank == 0 else 1)
        x, y = (int(round(v)) for v in s.center_px)
        cv2.putText(img, f"{rank + 1} {s.class_name} {s.suitability:.2f}", (x + 3, y),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1)
    return img
