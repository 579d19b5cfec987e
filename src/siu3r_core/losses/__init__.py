"""Training losses: photometric (+ LPIPS-VGG), Mask2Former mask loss with Hungarian matching, mask-guided depth
continuity, text referral, and their weighted total (paper Sec. "Training Objective", reference Sec. 6)."""

from .depth_continuity import depth_continuity_loss, paper_continuity, release_continuity
from .lpips import LPIPSVGG, LPIPSWeights, find_lpips_weights, load_lpips_vgg, lpips_available, lpips_loss
from .mask import MaskLossConfig, layer_mask_loss, mask_loss
from .matching import RELEASE_MATCH_COSTS, MatchCosts, hungarian_match, match_cost_matrix, solve_assignment
from .photometric import photometric_loss
from .points import point_sample, sample_uncertain_points
from .text import matched_query_targets, text_referral_loss
from .total import TERMS, LossWeights, total_loss

__all__ = [
    "LPIPSVGG",
    "LPIPSWeights",
    "LossWeights",
    "MaskLossConfig",
    "MatchCosts",
    "RELEASE_MATCH_COSTS",
    "TERMS",
    "depth_continuity_loss",
    "find_lpips_weights",
    "hungarian_match",
    "layer_mask_loss",
    "load_lpips_vgg",
    "lpips_available",
    "lpips_loss",
    "mask_loss",
    "match_cost_matrix",
    "matched_query_targets",
    "paper_continuity",
    "photometric_loss",
    "point_sample",
    "release_continuity",
    "sample_uncertain_points",
    "solve_assignment",
    "text_referral_loss",
    "total_loss",
]
