/* fm_replay.h: test harness shared by the host and Cortex-M4 ports (not part of the
 * controller firmware): configuration from a flat word list, the full state as a flat
 * list of words in a fixed order (the configuration from words: fm_params.h), and an FNV-1a-style 64-bit digest of that list, so a port can
 * report "every state word" of a tick in one number. The order is
 * firmware.cbind.STATE_WORDS; the tests compare the two. */
#ifndef FM_REPLAY_H
#define FM_REPLAY_H

#include <stdint.h>

#include "fm_controller.h"
#include "fm_params.h"

#define FM_CONFIG_WORDS FM_PARAM_COUNT
#define FM_STATE_CORE_WORDS 70
#define FM_STATE_WORDS (FM_STATE_CORE_WORDS + FM_SIG_COUNT + 1)

/* Write the FM_STATE_WORDS state words of st into out (firmware.cbind.STATE_WORDS). */
void fm_state_words(const fm_state_t *st, int64_t *out);

/* FNV-1a 64 with one step per word: h = (h ^ (uint64_t)w) * prime. */
uint64_t fm_words_digest(const int64_t *w, uint32_t n);

#endif /* FM_REPLAY_H */
