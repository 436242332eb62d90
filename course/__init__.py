"""The course package: exercises (``sfm``, ``nerf``, ``scnerf``), the autograder and its tools.

Importing it first sets the OpenMP wait policy that keeps torch fast on a busy machine
(``course.provided.threads.wait_passively``): it must happen before torch is loaded.
"""

from course.provided.threads import wait_passively

wait_passively()
