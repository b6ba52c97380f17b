"""snce_nav: crowd navigation with Social-NCE on a CrowdNav-exact batched simulator."""

__version__ = "0.1.0"
