/* fm_params.h: the controller's parameter set, read and written word by word, committed
 * whole (C twin of firmware_model/params.py; the CAN parameter service sits on top).
 *
 * The set is the configuration's FM_PARAM_COUNT words (the order of
 * firmware.cbind.config_words: a scale is mant, lsh, rsh; bools 0/1; a uint32 as its bit
 * pattern). A write stages one word after checking it against that word's bounds; nothing
 * reaches the controller until a commit, which takes the whole staged set at once, only
 * while the drive is disabled, only when the committer's CRC-32 of the staged words matches
 * the board's (no lost or stray write goes unnoticed), and only when fm_config_check
 * accepts the set. The caller then binds the new configuration at a tick boundary
 * (fm_init). The active set's CRC-32 is its signature (the status frame carries it).
 * No heap, no floating point, no C library. */
#ifndef FM_PARAMS_H
#define FM_PARAMS_H

#include <stdbool.h>
#include <stdint.h>

#include "fm_controller.h"

#define FM_PARAM_COUNT 50u

/* The result of a parameter request (firmware_model.params.ParamResult, same numbers). */
typedef enum {
    FM_PARAM_OK = 0,
    FM_PARAM_UNKNOWN_ID = 1,    /* id >= FM_PARAM_COUNT */
    FM_PARAM_OUT_OF_RANGE = 2,  /* the word is outside its bounds (fm_param_bounds): not staged */
    FM_PARAM_NOT_DISABLED = 3,  /* commit while the drive runs: nothing changes */
    FM_PARAM_CRC_MISMATCH = 4,  /* commit with another CRC than the staged set's: nothing changes */
    FM_PARAM_REFUSED = 5        /* fm_config_check refused the staged set (its code in *cfg_err) */
} fm_param_result_t;

typedef struct {
    int32_t staged[FM_PARAM_COUNT];
    int32_t active[FM_PARAM_COUNT];
    uint32_t active_crc; /* CRC-32 of active: the set's signature */
} fm_params_t;

/* The words of cfg (firmware.cbind.config_words order) into w[FM_PARAM_COUNT], and back. */
void fm_config_to_words(const fm_config_t *cfg, int32_t *w);
void fm_config_from_words(fm_config_t *cfg, const int32_t *w);

/* CRC-32 (IEEE 802.3, reflected, zlib's crc32) of n words, each as 4 bytes little-endian. */
uint32_t fm_params_crc(const int32_t *w, uint32_t n);

/* Bounds [lo, hi] of word id (a word outside them is never staged); false for an unknown id. */
bool fm_param_bounds(uint32_t id, int32_t *lo, int32_t *hi);

/* Start with cfg as both the active and the staged set. */
void fm_params_init(fm_params_t *p, const fm_config_t *cfg);

/* Word id of the staged (staged true) or the active set into *value. */
fm_param_result_t fm_params_read(const fm_params_t *p, uint32_t id, bool staged, int32_t *value);

/* Stage value as word id, bounds checked (any time: staging applies nothing). */
fm_param_result_t fm_params_write(fm_params_t *p, uint32_t id, int32_t value);

/* Staged := active (drop every staged write). */
void fm_params_discard(fm_params_t *p);

/* Take the staged set: only while disabled, with set_crc == fm_params_crc(staged), and only
 * if fm_config_check accepts it (else FM_PARAM_REFUSED with the code in *cfg_err; the
 * staged set stays for the committer to correct). On FM_PARAM_OK the staged words become
 * the active set and *cfg_out its configuration, for the caller to bind with fm_init at
 * the next tick boundary. *cfg_err is FM_CFG_OK unless the result is FM_PARAM_REFUSED. */
fm_param_result_t fm_params_commit(fm_params_t *p, uint32_t set_crc, bool disabled, fm_config_t *cfg_out,
                                   fm_cfg_err_t *cfg_err);

#endif /* FM_PARAMS_H */
