// Element access for the grid kernels, dense or bricked (compiled twice: see `// variants:`).
// Dense: the images are the grid itself. BRICKED: they are atlases of the pool, found through
// the page table (bricks.glsl); a non-resident brick reads as zero displacement, no flags.
// GRID_LOADER(fn, img) defines `vec4 fn(ivec3 e)` for one image; GRID_LOAD_IN / GRID_STORE_IN
// access element e of a brick whose slot `s` is already known (ignored when dense).
#ifdef BRICKED
#define GRID_LOADER(fn, img) vec4 fn(ivec3 e) { uint s_ = slot_of(e); return s_ == NOT_RESIDENT ? vec4(0.0) : imageLoad(img, texel_in(s_, e)); }
#define GRID_LOAD_IN(img, s, e) imageLoad(img, texel_in(s, e))
#define GRID_STORE_IN(img, s, e, v) imageStore(img, texel_in(s, e), v)
#else
#define GRID_LOADER(fn, img) vec4 fn(ivec3 e) { return imageLoad(img, e); }
#define GRID_LOAD_IN(img, s, e) imageLoad(img, e)
#define GRID_STORE_IN(img, s, e, v) imageStore(img, e, v)
#endif
