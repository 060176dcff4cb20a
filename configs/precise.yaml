# Profile for the most accurate clouds: the Blais-Rioux 4-tap line detector measured
# 6.9 um median / 11.8 um RMS against 10.5 / 18.6 for BR4 on the virtual rig (docs/decode.md).
# Use with --profile precise.
decode:
  subpixel: blais_rioux4
