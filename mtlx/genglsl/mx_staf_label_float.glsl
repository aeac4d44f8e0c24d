#include "mx_staf_lib.glsl"

void mx_staf_label_float(sampler2D labels, int curve_set, vec2 texcoord, int uaddressmode,
                         int vaddressmode, out float result)
{
    float label = mx_staf_factor(labels, texcoord, 0.0, uaddressmode, vaddressmode, 0).r;
    result = int(floor(label + 0.5)) == curve_set ? 1.0 : 0.0;
}
