// Which inverse bricks deformed tissue of a resident forward brick can map to: the forward
// brick's model-space box grown by half an element and the largest displacement component, plus
// one inverse element for the renderer's interpolation. Shared by inverse_request.comp (makes
// them resident) and inverse_release.comp (releases the resident ones no forward brick reaches).
// The includer has included bricks.glsl and declares `fwd_words`, `check_words` and the push
// constants `pc` (fwd_dims, inv_dims, box).

// The inclusive range [b0, b1] of inverse bricks reached from forward brick `b`.
void inverse_bricks_reached(uint b, out ivec3 b0, out ivec3 b1) {
    ivec3 fbd = brick_dims(pc.fwd_dims.xyz);
    ivec3 bc = brick_coord(b, fbd);
    vec3 hf = pc.box.xyz / vec3(pc.fwd_dims.xyz);
    vec3 hi = pc.box.xyz / vec3(pc.inv_dims.xyz);
    float reach = uintBitsToFloat(check_words[4]);
    vec3 lo = (vec3(bc * BRICK) - 0.5) * hf - reach;
    vec3 up = (vec3((bc + 1) * BRICK) + 0.5) * hf + reach;
    ivec3 j0 = max(ivec3(floor(lo / hi - 0.5)) - 1, ivec3(0));
    ivec3 j1 = min(ivec3(ceil(up / hi - 0.5)) + 1, pc.inv_dims.xyz - 1);
    b0 = j0 / BRICK;
    b1 = j1 / BRICK;
}
