"""The frame's passes, one module each (raster, shadows, direct, ssr, raytrace, compose), and the
lighting they share (lights, material, shading)."""
