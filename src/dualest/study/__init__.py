"""Running a whole study and writing its results folder (:mod:`.runner`), the noise-draw reruns
(:mod:`.robustness`), the files (:mod:`.io`) and ``summary.md`` (:mod:`.report`)."""

from .io import environment, prepare_out_dir, write_results
from .report import claims, eigen_angles, fmt, model_eigen_angles, summary_markdown
from .robustness import measurements, noise_draw_robustness, robustness_markdown
from .runner import StudyOutput, estimate_and_score, estimate_study, finish_study

__all__ = ["StudyOutput", "claims", "eigen_angles", "environment", "estimate_and_score", "estimate_study",
           "finish_study", "fmt", "measurements", "model_eigen_angles", "noise_draw_robustness", "prepare_out_dir",
           "robustness_markdown", "summary_markdown", "write_results"]
