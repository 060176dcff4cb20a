# Profile for dark or glossy objects and weak projectors: accept less contrast, keep the
# other checks. Use with --profile low-contrast.
decode:
  min_contrast: 8.0
  min_line_strength: 0.15
