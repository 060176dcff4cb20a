# Profile for the most accurate clouds: the Blais-Rioux 4-tap line detector measured
# 7 um median / 17 um RMS against 10 / 21 for BR4 on the virtual rig (docs/decode.md).
# Use with --profile precise.
decode:
  subpixel: blais_rioux4
