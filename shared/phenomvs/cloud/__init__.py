"""Point clouds: the container, file formats, filters, ground and plant isolation."""

from phenomvs.cloud.pointcloud import PointCloud

__all__ = ["PointCloud"]
