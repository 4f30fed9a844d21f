/* ddnd_rounding.h: the rounding of ddnd_requantize, for builds of the templates themselves.
 *
 * ddnd-deploy emit writes its own ddnd_rounding.h beside every network it emits, fixing
 * DDND_ROUNDING_ORT to the rounding the network was lowered with (and refusing a conflicting
 * -DDDND_ROUNDING_ORT). This default serves builds of the kernels without a network (the kernel
 * tests): the gap8 rounding, unless the compiler is given -DDDND_ROUNDING_ORT=1.
 */
#ifndef DDND_ROUNDING_H
#define DDND_ROUNDING_H

#ifndef DDND_ROUNDING_ORT
#define DDND_ROUNDING_ORT 0
#endif
#define DDND_ROUNDING_NAME (DDND_ROUNDING_ORT ? "ort" : "gap8")

#endif /* DDND_ROUNDING_H */
