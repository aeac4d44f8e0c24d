#include "mx_staf_lib.glsl"

void mx_staf_image_color3(sampler2D A, sampler2D D, sampler2D R, sampler2D O, float time,
                          sampler2D phi, int phi_samples, vec3 j_min, vec3 j_max,
                          vec2 texcoord, int uaddressmode,
                          int vaddressmode, int filtertype, out vec3 result)
{
    float lod = mx_staf_lod(A, texcoord);  // the four maps share one size
    vec3 a = mx_staf_factor(A, texcoord, lod, uaddressmode, vaddressmode, filtertype).rgb;
    vec3 d = mx_staf_factor(D, texcoord, lod, uaddressmode, vaddressmode, filtertype).rgb;
    vec3 r = mx_staf_factor(R, texcoord, lod, uaddressmode, vaddressmode, filtertype).rgb;
    vec3 o = mx_staf_factor(O, texcoord, lod, uaddressmode, vaddressmode, filtertype).rgb;
    vec3 tp = r * time - o;
    vec3 curve = vec3(mx_staf_curve(phi, tp.x, j_min.x, j_max.x, 1).r,
                      mx_staf_curve(phi, tp.y, j_min.y, j_max.y, 1).g,
                      mx_staf_curve(phi, tp.z, j_min.z, j_max.z, 1).b);
    result = a * curve + d;
}
