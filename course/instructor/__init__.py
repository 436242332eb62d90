"""The instructor's tools, never released: the student release, Gradescope, batch grading.

- ``release``: ``course release`` (the course package minus this one);
- ``gradescope``: ``course gradescope``;
- ``grade_batch``: ``course grade-batch``;
- ``submission``: grading one submission in isolation (used by both).
"""
