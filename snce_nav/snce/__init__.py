"""Social-NCE (Liu, Yan, Alahi, ICCV 2021): contrastive learning with social negative sampling."""
from snce_nav.snce.heads import EventEncoder, ProjectionHead
from snce_nav.snce.loss import Sampling, SocialNCE, SocialNCEConfig, info_nce
from snce_nav.snce.sampling import positive_samples, random_negatives, social_negatives

__all__ = ["EventEncoder", "ProjectionHead", "Sampling", "SocialNCE", "SocialNCEConfig", "info_nce",
           "positive_samples", "random_negatives", "social_negatives"]
