"""One module a file format: :mod:`~phenomvs.cloud.formats.ply`, :mod:`~phenomvs.cloud.formats.pcd`
(with :mod:`~phenomvs.cloud.formats.lzf`), :mod:`~phenomvs.cloud.formats.text` and
:mod:`~phenomvs.cloud.formats.las`; :mod:`~phenomvs.cloud.formats.common` holds what they share.

Use :mod:`phenomvs.cloud.io`, which picks the module by extension and turns every failure into one
:class:`~phenomvs.errors.CloudFormatError`; each module's docstring says what its format holds and how
it is read and written.
"""
