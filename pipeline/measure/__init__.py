"""Measurements that the benches report and the tests check, kept apart from the stages:
a triangulated board's flatness (``board_plane``), where its bow comes from
(``board_evidence``) and how well posed scans fit one another (``pair_fit``)."""
