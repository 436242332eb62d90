"""What the exercises and the notebooks build on: the one room students import from.

Nothing here is an exercise; the stubs, the reference solutions and the notebooks call it.

- ``checks``: input validation with one wording for every exercise;
- ``geometry``: projection, rotations, the OpenGL/OpenCV conversion, the radial camera model;
- ``metrics``: PSNR and SSIM;
- ``plotting``: the drawing helpers of the notebooks and figures;
- ``reconstruction``: the result type of the SfM pipeline (module 8);
- ``two_view``: the planar, panoramic and collinear tests of an image pair (module 8);
- ``threads``: the thread policy of NumPy's BLAS and of torch on a shared machine.

The other packages of ``course`` serve other readers: ``course.data`` (formats and
features), ``course.engine`` (what the commands run: trainers, ``course sfm``),
``course.evaluation`` (scores against ground truth), ``course.figures`` (the instructor's
report) and ``course.instructor`` (release and grading tools, never released).
The project's docs (``docs/architecture.md``, in the instructor's tree) draw the whole layout.
"""
