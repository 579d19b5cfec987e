"""File formats: PLY, scene bundles, images, animations (GIF/MP4), COLMAP, nerfstudio."""
