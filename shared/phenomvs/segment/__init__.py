"""Organ segmentation of an isolated plant cloud: main stem, leaves (one instance each), fruit.

    from phenomvs.segment import segment_plant
    seg = segment_plant(points, colors)   # seg.label (Organ codes), seg.instance
"""

from phenomvs.segment.core import Segmentation, SegmentOptions, segment_plant

__all__ = ["SegmentOptions", "Segmentation", "segment_plant"]
