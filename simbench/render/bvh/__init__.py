"""The trees the ray tracer walks: the acceleration-structure protocol and its implementations
(accel), our LBVH (lbvh: layout, refit, traversal) and its builders (build, ploc, hploc), host
queries (query), and both triangle lists as one indexable set (triangles)."""
