// Texture reads of the STAF nodes (staf_genglsl_impl.mtlx says why they are done here).
#include "libraries/stdlib/genglsl/lib/$fileTransformUv"

// phi at effective time tp: the curve's samples over [j_min, j_max] at level 0, linear
// between neighbours (closest: the nearest sample). Any sampler state, any texture width.
vec4 mx_staf_curve(sampler2D phi, float tp, float j_min, float j_max, int filtertype)
{
    int n = textureSize(phi, 0).x;
    float span = j_max - j_min;
    float s = (span > 0.0 ? clamp((tp - j_min) / span, 0.0, 1.0) : 0.0) * float(n - 1);
    if (filtertype == 0)
    {
        return texelFetch(phi, ivec2(int(floor(s + 0.5)), 0), 0);
    }
    int i0 = min(int(floor(s)), max(n - 2, 0));
    return mix(texelFetch(phi, ivec2(i0, 0), 0), texelFetch(phi, ivec2(min(i0 + 1, n - 1), 0), 0),
               s - float(i0));
}

// Address modes, in the enum's order: 0 constant, 1 clamp, 2 periodic, 3 mirror.
bool mx_staf_outside(vec2 uv, int uaddressmode, int vaddressmode)
{
    return (uaddressmode == 0 && (uv.x < 0.0 || uv.x > 1.0)) ||
           (vaddressmode == 0 && (uv.y < 0.0 || uv.y > 1.0));
}

// i modulo n in [0, n), also for negative i (GLSL's % is undefined there).
int mx_staf_mod(int i, int n)
{
    return i - n * int(floor(float(i) / float(n)));
}

// Texel index i of a row or column of n texels under an address mode.
int mx_staf_index(int i, int n, int mode)
{
    if (mode == 2)
    {
        return mx_staf_mod(i, n);
    }
    if (mode == 3)
    {
        int m = mx_staf_mod(i, 2 * n);
        return m < n ? m : 2 * n - 1 - m;
    }
    return clamp(i, 0, n - 1);
}

ivec2 mx_staf_texel(ivec2 ij, ivec2 size, int uaddressmode, int vaddressmode)
{
    return ivec2(mx_staf_index(ij.x, size.x, uaddressmode),
                 mx_staf_index(ij.y, size.y, vaddressmode));
}

// Bilinear interpolation of mip level `level` at texture coordinate st, from its texels
// (texelFetch: no sampler state, no driver filtering, enters the result).
vec4 mx_staf_bilinear(sampler2D tex, vec2 st, int level, int uaddressmode, int vaddressmode)
{
    // The level's size by the GL chain (floor halving), not textureSize(tex, level): with a
    // level that differs between the pixels of one SIMD group (where lod crosses an
    // integer), Mesa's llvmpipe answers one pixel's size for all of them.
    ivec2 size = max(textureSize(tex, 0) >> level, ivec2(1));
    vec2 p = st * vec2(size) - 0.5;
    vec2 base = floor(p);
    vec2 w = p - base;
    ivec2 i0 = ivec2(base);
    vec4 t00 = texelFetch(tex, mx_staf_texel(i0, size, uaddressmode, vaddressmode), level);
    vec4 t10 = texelFetch(tex, mx_staf_texel(i0 + ivec2(1, 0), size, uaddressmode,
                                             vaddressmode), level);
    vec4 t01 = texelFetch(tex, mx_staf_texel(i0 + ivec2(0, 1), size, uaddressmode,
                                             vaddressmode), level);
    vec4 t11 = texelFetch(tex, mx_staf_texel(i0 + ivec2(1, 1), size, uaddressmode,
                                             vaddressmode), level);
    return mix(mix(t00, t10, w.x), mix(t01, t11, w.x), w.y);
}

// The isotropic level of detail of a map of `tex`'s size at uv (< 0: magnified).
float mx_staf_lod(sampler2D tex, vec2 uv)
{
    vec2 size = vec2(textureSize(tex, 0));
    vec2 dx = dFdx(uv) * size;
    vec2 dy = dFdy(uv) * size;
    return 0.5 * log2(max(max(dot(dx, dx), dot(dy, dy)), 1e-20));
}

// A factor map at uv: bilinear on level floor(lod), blended with the next level
// (trilinear) when minified; closest: the texel's own value at level 0.
vec4 mx_staf_factor(sampler2D tex, vec2 uv, float lod, int uaddressmode, int vaddressmode,
                    int filtertype)
{
    if (mx_staf_outside(uv, uaddressmode, vaddressmode))
    {
        return vec4(0.0);
    }
    vec2 st = mx_transform_uv(uv, vec2(1.0), vec2(0.0));
    ivec2 size = textureSize(tex, 0);
    if (filtertype == 0)
    {
        return texelFetch(tex, mx_staf_texel(ivec2(floor(st * vec2(size))), size, uaddressmode,
                                             vaddressmode), 0);
    }
    float top = floor(log2(float(max(size.x, size.y))));
    float level = clamp(lod, 0.0, top);
    int l0 = int(floor(level));
    vec4 value = mx_staf_bilinear(tex, st, l0, uaddressmode, vaddressmode);
    float blend = level - float(l0);
    if (blend > 0.0)
    {
        value = mix(value, mx_staf_bilinear(tex, st, l0 + 1, uaddressmode, vaddressmode), blend);
    }
    return value;
}
