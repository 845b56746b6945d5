#version 460
// The inverse grid's residency: inverse bricks are needed where deformed tissue can map to,
// i.e. around every resident forward brick, dilated by the largest displacement. One workgroup
// per resident forward brick requests the inverse bricks it reaches (inverse_reach.glsl);
// brick_alloc.comp on the inverse pool then makes them resident. inverse_release.comp, run
// before this, gives back the resident inverse bricks that no forward brick reaches any more.
#define PAGE_BINDING 0
#define BRICKS_BINDING 1
#include "bricks.glsl"

layout(local_size_x = 64) in;

// The forward pool's bookkeeping (BrickState header of BRICK_STATE_WORDS = 21 words, then data).
layout(set = 0, binding = 2, std430) readonly buffer ForwardBricks { uint fwd_words[]; };
// The constraint check's result: word 4 = float bits of the largest displacement component.
layout(set = 0, binding = 3, std430) readonly buffer Check { uint check_words[]; };

layout(push_constant) uniform Push {
    ivec4 fwd_dims;
    ivec4 inv_dims;
    vec4 box;       // xyz = model box
} pc;

#include "inverse_reach.glsl"

void main() {
    ivec3 ibd = brick_dims(pc.inv_dims.xyz);
    uint b = fwd_words[BRICK_STATE_WORDS + fwd_words[15] + gl_WorkGroupID.x];
    ivec3 b0, b1;
    inverse_bricks_reached(b, b0, b1);
    ivec3 n = b1 - b0 + 1;
    uint count = uint(n.x * n.y * n.z);
    for (uint i = gl_LocalInvocationIndex; i < count; i += 64u) {
        ivec3 o = ivec3(int(i) % n.x, (int(i) / n.x) % n.y, int(i) / (n.x * n.y));
        request_brick(b0 + o, ibd);
    }
}
