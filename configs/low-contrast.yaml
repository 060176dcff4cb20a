# Profile for dark or glossy objects and weak projectors: accept less contrast (6 grey levels
# is still about 2.8 sigma of the virtual camera's noise on white - black; the default is 8)
# and weaker lines, keep the other checks. Use with --profile low-contrast.
decode:
  min_contrast: 6.0
  min_line_strength: 0.15
